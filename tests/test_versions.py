"""gshoi --version, gshoi.__version__ and the versions block every JSON report carries."""

from __future__ import annotations

import tomllib
from importlib import metadata
from pathlib import Path

import pytest

import gshoi
from gshoi.cli import main
from gshoi.versions import KEY_PACKAGES, emit_report, installed_versions, with_versions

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


def test_emit_report_prints_and_writes_the_same_json_with_versions(tmp_path, capsys):
    import json

    import numpy as np

    out = tmp_path / "r.json"
    text = emit_report({"mm": np.float32(1.5), "n": 3}, str(out))
    assert capsys.readouterr().out == text + "\n" and out.read_text() == text + "\n"
    got = json.loads(text)
    assert got["mm"] == 1.5 and got["n"] == 3 and got["versions"] == installed_versions()
    emit_report({"a": 1})  # no file
    assert json.loads(capsys.readouterr().out)["a"] == 1


def test_cli_version_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = " ".join(capsys.readouterr().out.split())
    assert out.startswith(f"gshoi {gshoi.__version__} (Python ")
    for pkg in ("numpy", "manifold3d", "torch"):
        assert f"{pkg} {metadata.version(pkg)}" in out
