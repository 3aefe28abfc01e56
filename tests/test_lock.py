"""requirements.lock agrees with pyproject.toml, the Makefile and (under `make test`) the venv.

The lock is what `make` installs (see the README's developer section); a package declared
in one file and missing from the other, or pinned outside its declared range, fails here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]
BUILD_TOOLS = ("pip", "setuptools")  # installed from the lock before gshoi; nothing requires them
LOCKED_EXTRA = "dev"  # what `make` installs (`pip install -e ".[dev]"`); the lock covers exactly it


def read_lock(path: Path) -> tuple[dict[str, str], list[str]]:
    """``({name: version}, problems)`` of a constraints file of ``name==version`` lines."""
    pins: dict[str, str] = {}
    problems = []
    for n, raw in enumerate(path.read_text().splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([0-9][A-Za-z0-9.!+_-]*)", line)
        if m is None:
            problems.append(f"{path.name}:{n}: {raw!r} is not an exact `name==version` pin")
            continue
        name = canonicalize_name(m[1])
        if name in pins:
            problems.append(f"{path.name}:{n}: {name} is pinned twice")
        pins[name] = m[2]
    return pins, problems


def declared(pyproject: Path, root_extra: str = LOCKED_EXTRA) -> list[Requirement]:
    """Every requirement of gshoi and of the extras that ``gshoi[root_extra]`` pulls in, with
    self-references (gshoi[sim]) expanded. An extra outside it (``viz``: rerun-sdk, 187 MB) is
    optional and not locked."""
    project = tomllib.loads(pyproject.read_text())["project"]
    extras = project.get("optional-dependencies", {})
    reqs = [Requirement(r) for r in project["dependencies"]]
    todo, seen = [root_extra], set()
    while todo:
        extra = todo.pop()
        if extra in seen:
            continue
        seen.add(extra)
        for r in map(Requirement, extras.get(extra, [])):
            if canonicalize_name(r.name) == "gshoi":
                todo += sorted(r.extras)
            else:
                reqs.append(r)
    return reqs


def lock_problems(pyproject: Path, lock: Path, makefile: Path) -> list[str]:
    """What is wrong between the three files (empty when they agree)."""
    pins, problems = read_lock(lock)
    if "gshoi" in pins:
        problems.append("the lock pins gshoi itself")
    for req in declared(pyproject):
        if req.marker is not None and not req.marker.evaluate():
            continue
        name = canonicalize_name(req.name)
        if name not in pins:
            problems.append(f"{req} is declared in {pyproject.name} but missing from {lock.name}")
        elif not req.specifier.contains(pins[name], prereleases=True):
            problems.append(f"{lock.name} pins {name}=={pins[name]}, outside {pyproject.name}'s {req}")
    for tool in BUILD_TOOLS:
        if tool not in pins:
            problems.append(f"{lock.name} does not pin the build tool {tool}")
    m = re.search(r"^TORCH\s*:?=\s*torch==(\S+)", makefile.read_text(), re.M)
    if m is None:
        problems.append(f"{makefile.name} has no `TORCH := torch==VERSION` line")
    elif pins.get("torch") != m[1]:
        problems.append(f"{makefile.name} installs torch=={m[1]} but {lock.name} pins {pins.get('torch')}")
    return problems


def required_closure(roots: list[Requirement]) -> set[str]:
    """Installed distributions that ``roots`` need, transitively (markers and extras honoured)."""
    seen: set[str] = set()
    todo = [(r, frozenset(r.extras)) for r in roots]
    while todo:
        req, extras = todo.pop()
        env_extras = extras or {""}
        if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in env_extras):
            continue
        name = canonicalize_name(req.name)
        key = f"{name}[{','.join(sorted(extras))}]"
        if key in seen:
            continue
        seen.add(key)
        try:
            requires = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue  # not installed: the venv-vs-lock comparison reports it
        for sub in requires:
            sub_req = Requirement(sub)
            marker = sub_req.marker
            if marker is not None and not any(marker.evaluate({"extra": e}) for e in (extras or {""})):
                continue
            sub_req.marker = None
            todo.append((sub_req, frozenset(sub_req.extras)))
    return {k.split("[", 1)[0] for k in seen}


def test_lock_agrees_with_pyproject_and_makefile(tmp_path):
    lock = ROOT / "requirements.lock"
    if os.environ.get("GSHOI_UNLOCKED"):
        # `make test-latest`: check the lock that `make lock` would write from this venv instead.
        lock = tmp_path / "requirements.lock"
        writer = ROOT / "tools" / "write_lock.py"
        subprocess.run([sys.executable, str(writer), "--out", str(lock)], check=True)
    assert lock_problems(ROOT / "pyproject.toml", lock, ROOT / "Makefile") == []


def test_checker_catches_each_kind_of_disagreement(tmp_path):
    pins, _ = read_lock(ROOT / "requirements.lock")
    lock = tmp_path / "requirements.lock"
    good = {**pins}
    bad = {k: v for k, v in good.items() if k not in ("scipy", "pip")}
    bad["manifold3d"] = "5.0.0"  # above the declared <5
    bad["torch"] = "2.14.1"  # not the Makefile's torch
    lock.write_text(
        "\n".join(f"{k}=={v}" for k, v in bad.items()) + "\nnumpy==2.4.6\nnot a pin\ngshoi==0.2.0\n"
    )
    problems = "\n".join(lock_problems(ROOT / "pyproject.toml", lock, ROOT / "Makefile"))
    names = {canonicalize_name(r.name) for r in declared(ROOT / "pyproject.toml")}
    assert {"mcap", "av", "mujoco", "pytest"} <= names and "rerun-sdk" not in names  # [viz] is not locked
    for expected in (
        "scipy>=1.11 is declared",
        "pins manifold3d==5.0.0, outside",
        "build tool pip",
        "installs torch==2.13.0 but",
        "numpy is pinned twice",
        "'not a pin' is not an exact",
        "pins gshoi itself",
    ):
        assert expected in problems, (expected, problems)


def _installed() -> dict[str, str]:
    out = {}
    for dist in metadata.distributions():
        name = canonicalize_name(dist.metadata["Name"] or "")
        if name and name != "gshoi":
            out[name] = dist.version.split("+")[0]
    return out


def test_the_venv_is_the_lock_and_every_pin_is_needed():
    """Under `make test` (GSHOI_LOCKED=1) the venv must be exactly the lock; elsewhere this runs
    only if it happens to be. Then every pin must be needed by gshoi[dev] or be a build tool."""
    pins, _ = read_lock(ROOT / "requirements.lock")
    installed = _installed()
    diff = sorted(
        f"{n}: lock {pins.get(n, '-')}, installed {installed.get(n, '-')}"
        for n in set(pins) | set(installed)
        if pins.get(n) != installed.get(n)
    )
    if diff and not os.environ.get("GSHOI_LOCKED"):
        pytest.skip(f"not the locked environment ({len(diff)} differences); `make test` checks it")
    assert diff == [], "the venv differs from requirements.lock:\n" + "\n".join(diff)
    needed = required_closure(declared(ROOT / "pyproject.toml")) | set(BUILD_TOOLS)
    assert sorted(set(pins) - needed) == [], "pins nothing requires (run `make lock`)"
