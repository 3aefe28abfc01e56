"""What is installed: gshoi's version and the resolved versions of its key dependencies.

Every JSON report gshoi writes carries :func:`installed_versions` under ``"versions"``, so a
number can always be traced to the releases that produced it. Versions are read from
package metadata, without importing the packages (mujoco or torch stay unloaded).
"""

from __future__ import annotations

import platform
from importlib import metadata

from gshoi import __version__

#: Distributions whose releases have changed gshoi's results or broken its API use.
KEY_PACKAGES = (
    "torch",
    "numpy",
    "scipy",
    "trimesh",
    "manifold3d",
    "libigl",
    "numba",
    "safetensors",
    "mujoco",
    "coacd",
    "dynamixel-sdk",
    "pyserial",
)


def installed_versions(packages: tuple[str, ...] = KEY_PACKAGES) -> dict[str, str]:
    """``{"gshoi": ..., "python": ..., <package>: <version> | "not installed"}``."""
    out = {"gshoi": __version__, "python": platform.python_version()}
    for pkg in packages:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def version_line() -> str:
    """One line for ``gshoi --version``: gshoi, Python and the key packages that are present."""
    v = installed_versions()
    deps = ", ".join(
        f"{k} {val}" for k, val in v.items() if k not in ("gshoi", "python") and val != "not installed"
    )
    return f"gshoi {v['gshoi']} (Python {v['python']}; {deps})"


def with_versions(report: dict) -> dict:
    """``report`` with :func:`installed_versions` under ``"versions"`` (what every JSON report carries)."""
    return {**report, "versions": installed_versions()}


def emit_report(report: dict, out: str | None = None) -> str:
    """Print a benchmark's JSON report (with versions) to stdout and, if ``out``, write it there."""
    import json
    from pathlib import Path

    text = json.dumps(with_versions(report), indent=1, default=float)
    if out:
        Path(out).write_text(text + "\n")
    print(text)
    return text
