"""`gshoi demo` from the installed package: the shipped checkpoint and the bundled sequence."""

import json

import numpy as np
from PIL import Image

import gshoi
from gshoi.cli import main


def test_demo_runs_and_improves_on_its_input(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--size", "64", "--views", "2"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["versions"]["gshoi"] == gshoi.__version__ and report["versions"]["torch"] != "not installed"
    m = report["metrics"]
    assert list(m) == ["noisy input", "J2GS + diffusion", "+ GDP + push", "ground truth"]
    noisy, final, gt = m["noisy input"], m["+ GDP + push"], m["ground truth"]
    # The denoiser must beat its own input on joint error; GDP must not leave deeper penetration.
    assert final["mpjpe_mm"] < noisy["mpjpe_mm"]
    assert final["pd_max_mm"] <= noisy["pd_max_mm"] + 1e-6
    assert gt["mpjpe_mm"] == 0.0
    img = np.asarray(Image.open(out / "before_after.png"))
    assert img.shape[:2] == (4 * 64, 2 * 64) and img.std() > 5
    assert (out / "metrics.md").read_text().count("|") > 20
    assert "denoised" in capsys.readouterr().out
