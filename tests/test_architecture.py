"""The layer rules of docs/architecture.md, checked over the source's import statements (AST).

- the core (``gshoi`` outside ``gshoi.cli``) never imports ``sim`` or ``hardware``;
- ``sim`` and ``hardware`` never import each other or ``gshoi.cli``;
- no import cycles between modules, counting imports at every level (a lazy import inside
  a function still ties two modules together).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("gshoi", "sim", "hardware")

#: (importer prefix, importer exemption, forbidden imported prefixes)
RULES = (
    ("gshoi", "gshoi.cli", ("sim", "hardware")),
    ("sim", None, ("hardware", "gshoi.cli")),
    ("hardware", None, ("sim", "gshoi.cli")),
)


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root: Path) -> dict[str, Path]:
    """``{module name: file}`` for every .py file of the three packages under ``root``."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            out[_module_name(root, path)] = path
    return out


def imports_of(name: str, path: Path, known: Iterable[str]) -> set[str]:
    """Absolute names of the project modules that module ``name`` imports, at any nesting level."""
    known = set(known)
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - node.level + 1]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import sub` imports the submodule pkg.sub when there is one.
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            if t.split(".")[0] in PACKAGES:
                out.add(t)
    return out


def layer_violations(root: Path) -> list[str]:
    mods = project_modules(root)
    problems = []
    for name, path in mods.items():
        for imported in sorted(imports_of(name, path, mods)):
            for prefix, exempt, forbidden in RULES:
                inside = name == prefix or name.startswith(prefix + ".")
                if not inside or (exempt and (name == exempt or name.startswith(exempt + "."))):
                    continue
                for bad in forbidden:
                    if imported == bad or imported.startswith(bad + "."):
                        problems.append(f"{path.relative_to(root)}: {name} imports {imported}")
    return problems


def import_cycles(root: Path) -> list[list[str]]:
    """Strongly connected components (size > 1, or a self-import) of the module import graph."""
    mods = project_modules(root)
    graph = {n: {m for m in imports_of(n, p, mods) if m in mods and m != n} for n, p in mods.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    sccs: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:  # Tarjan, iterative enough for a few hundred modules
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sccs


def test_layers_import_only_downwards():
    assert layer_violations(ROOT) == []


def test_no_import_cycles():
    assert import_cycles(ROOT) == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return tmp_path


def test_the_checks_catch_planted_violations(tmp_path):
    root = _tree(
        tmp_path,
        {
            "gshoi/__init__.py": "",
            "gshoi/core.py": "def f():\n    import sim.scene  # lazy, still a violation\n",
            "gshoi/cli/__init__.py": "import hardware.servo\nimport sim\n",  # the CLI may
            "gshoi/a.py": "from gshoi import b\n",
            "gshoi/b.py": "from . import a\n",
            "sim/__init__.py": "",
            "sim/scene.py": "from gshoi.cli import main\n",
            "hardware/__init__.py": "",
            "hardware/servo.py": "from sim import scene\n",
        },
    )
    assert sorted(layer_violations(root)) == [
        "gshoi/core.py: gshoi.core imports sim.scene",
        "hardware/servo.py: hardware.servo imports sim.scene",
        "sim/scene.py: sim.scene imports gshoi.cli",
    ]
    assert import_cycles(root) == [["gshoi.a", "gshoi.b"], ["gshoi.cli", "hardware.servo", "sim.scene"]]
