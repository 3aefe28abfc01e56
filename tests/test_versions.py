"""gshoi --version, gshoi.__version__ and the versions block every JSON report carries."""

from __future__ import annotations

import tomllib
from importlib import metadata
from pathlib import Path

import pytest

import gshoi
from gshoi.cli import main
from gshoi.versions import KEY_PACKAGES, installed_versions, with_versions

ROOT = Path(__file__).resolve().parents[1]


def test_version_is_single_sourced_and_installed():
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dynamic"] == ["version"]
    assert metadata.version("gshoi") == gshoi.__version__  # the installed metadata comes from gshoi/__init__


def test_installed_versions_read_package_metadata():
    v = installed_versions()
    assert v["gshoi"] == gshoi.__version__ and set(KEY_PACKAGES) <= set(v)
    assert v["numpy"] == metadata.version("numpy") and v["torch"] == metadata.version("torch")
    assert installed_versions(("no-such-package-xyz",))["no-such-package-xyz"] == "not installed"
    assert with_versions({"a": 1}) == {"a": 1, "versions": v}


def test_cli_version_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert out.startswith(f"gshoi {gshoi.__version__} (Python ")
    for pkg in ("numpy", "manifold3d", "torch"):
        assert f"{pkg} {metadata.version(pkg)}" in out
