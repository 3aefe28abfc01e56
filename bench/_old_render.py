"""The fast depth renderer as it was at an earlier commit, loaded beside the current one (bench only).

bench/splat.py times the current kernel against the kernel before issue 17 in the same process
(the machine is shared, so only same-process ratios mean much). The four modules of the old
renderer are read from git (``git show REV:path``), their imports of each other renamed to a
private package, and written to ~/.cache/gshoi-bench/ so numba's on-disk cache survives runs.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]
_MODULES = ("fast_depth", "_depth_numba", "_depth_reach", "culling")
#: the last commit before issue 17's early stop (merge of rel-fuzz on main)
BASELINE_REV = "3504e0a"


def load_old_render(rev: str = BASELINE_REV) -> ModuleType:
    """→ the old ``gshoi.render.fast_depth`` module at ``rev`` (its render_depth, _render_numba)."""
    sha = subprocess.run(
        ["git", "rev-parse", "--short=12", rev], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout.strip()
    pkg = f"gshoi_old_render_{sha}"
    base = Path.home() / ".cache" / "gshoi-bench" / pkg
    target = base / pkg
    target.mkdir(parents=True, exist_ok=True)
    (target / "__init__.py").write_text("")
    for name in _MODULES:
        src = subprocess.run(
            ["git", "show", f"{sha}:gshoi/render/{name}.py"],
            cwd=ROOT,
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        for other in _MODULES:
            src = src.replace(f"gshoi.render.{other}", f"{pkg}.{other}")
        src = src.replace("from gshoi.render import _depth_numba", f"from {pkg} import _depth_numba")
        path = target / f"{name}.py"
        if not path.is_file() or path.read_text() != src:
            path.write_text(src)
    if str(base) not in sys.path:
        sys.path.insert(0, str(base))
    return importlib.import_module(f"{pkg}.fast_depth")
