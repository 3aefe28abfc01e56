"""gshoi.eval.dataset and ``gshoi evaluate`` on a tiny dataset built with DatasetWriter."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import torch

from gshoi.cli.evaluate import register
from gshoi.data.dataset import DatasetWriter
from gshoi.data.shapes import make_shape
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.eval.dataset import TABLE_COLUMNS, evaluate_dataset, hand_gaussians_for, markdown_table
from gshoi.eval.metrics import MetricConfig
from gshoi.gaussians.synthetic import synthetic_object_gaussians

FAST = MetricConfig(views=1, size=32, render_frames=1, iv_frames=1, iv_pitch_mm=4.0)
NUM = 300  # hand Gaussians


def _track(hand, z: float, bend: float, F: int = 6) -> PoseTrack:
    pose = torch.zeros(F, 16, 3)
    pose[:, 1:, 2] = bend
    trans = torch.tensor([0.0, 0.0, z]).expand(F, 3).clone()
    return PoseTrack.from_pose(hand, pose, trans, object_id="sphere-0")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    hand = hand_gaussians_for("right", NUM).hand
    mesh = make_shape("sphere")  # radius 37.5 mm at the origin
    w = DatasetWriter(root, preset="test")
    w.add_object(
        "sphere-0", mesh, synthetic_object_gaussians(mesh, n_surface=300, n_interior=30), split="test"
    )
    for i, z in enumerate((0.09, 0.10)):
        w.add_sequence(f"s{i}", "sphere-0", _track(hand, z, 0.2), _track(hand, z - 0.005, 0.3))
    w.add_object("box-0", make_shape("box"), None, split="train")  # other split: not evaluated
    w.write_manifest()
    _track(hand, 0.09 - 0.01, 0.2).save(root / "sequences" / "s0" / "shifted.npz")  # 10 mm off GT
    (root / "sequences" / "s1" / "shifted.npz").write_bytes(b"not an npz")  # a bad file
    return root


def test_evaluate_dataset_keys_counts_and_values(data_dir):
    rep = evaluate_dataset(
        data_dir, "test", ["gt", "noisy", "shifted", "j2gs"], config=FAST, hand_gaussians=NUM, progress=False
    )
    assert rep["counts"]["sequences"] == 2 and rep["counts"]["sequences_failed"] == 0
    m = rep["methods"]
    for name in ("gt", "noisy"):
        assert m[name]["evaluated"] == 2 and m[name]["missing"] == 0 and m[name]["failed"] == 0
        assert set(TABLE_COLUMNS) <= set(m[name]["mean"])
    assert (
        m["j2gs"]["evaluated"] == 0
        and m["j2gs"]["missing"] == 2
        and m["j2gs"]["missing_sequences"] == ["s0", "s1"]
    )
    assert m["shifted"]["evaluated"] == 1 and m["shifted"]["failed"] == 1 and "s1" in m["shifted"]["errors"]
    assert m["shifted"]["mean"]["mpjpe_mm"] == pytest.approx(10.0, abs=1e-3)  # a pure 10 mm translation
    gt = m["gt"]["mean"]
    assert gt["mpjpe_mm"] == 0.0 and gt["contact_iou"] == 1.0 and gt["ssim"] == pytest.approx(1.0)
    assert m["noisy"]["mean"]["mpjpe_mm"] > 1.0
    assert rep["parameters"]["size"] == 32 and rep["parameters"]["hand_gaussians"] == NUM
    table = markdown_table(rep)
    assert table.splitlines()[0].startswith("| track | pd_mean_mm") and "| j2gs |" in table
    json.dumps(rep)  # JSON-safe


def test_injected_sim_fn_and_workers(data_dir):
    calls = []

    def fake_sim(track, mesh_path, frames):
        calls.append((mesh_path.name, frames))
        return {"sim_disp_mm": float(track.trans[-1, 2] * 1e3), "success_6dir": 1.0, "other": 3}

    rep = evaluate_dataset(
        data_dir,
        "test",
        ["gt"],
        sim_fn=fake_sim,
        render=False,
        config=FAST,
        hand_gaussians=NUM,
        progress=False,
    )
    assert calls == [("mesh.obj", "last")] * 2
    mean = rep["methods"]["gt"]["mean"]
    assert mean["sim_disp_mm"] == pytest.approx(95.0, abs=1e-3) and "other" not in mean and "psnr" not in mean
    assert "success_6dir" in markdown_table(rep)
    par = evaluate_dataset(
        data_dir, "test", ["gt"], render=False, config=FAST, hand_gaussians=NUM, workers=2, progress=False
    )
    one = evaluate_dataset(
        data_dir, "test", ["gt"], render=False, config=FAST, hand_gaussians=NUM, progress=False
    )
    assert par["methods"]["gt"]["mean"]["pd_all_mm"] == pytest.approx(
        one["methods"]["gt"]["mean"]["pd_all_mm"]
    )


def test_bad_inputs(data_dir, tmp_path):
    with pytest.raises(GshoiError):
        evaluate_dataset(tmp_path, "test", ["gt"], progress=False)
    with pytest.raises(GshoiError, match="no sequences"):
        evaluate_dataset(data_dir, "val", ["gt"], progress=False)
    with pytest.raises(GshoiError):
        evaluate_dataset(data_dir, "test", ["../x"], progress=False)


def test_cli_writes_json_and_markdown(data_dir, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    out = tmp_path / "r" / "report.json"
    args = parser.parse_args(
        [
            "evaluate",
            "--data",
            str(data_dir),
            "--tracks",
            "gt,noisy,j2gs",
            "--out",
            str(out),
            "--views",
            "1",
            "--size",
            "32",
            "--frames",
            "1",
            "--iv-frames",
            "1",
            "--hand-gaussians",
            str(NUM),
            "--quiet",
        ]
    )
    assert args.func(args) == 0
    rep = json.loads(out.read_text())
    assert {"command", "versions", "parameters", "counts", "methods", "sequences"} <= set(rep)
    assert rep["versions"]["gshoi"] != "?" and rep["versions"]["numpy"] == np.__version__
    assert rep["methods"]["j2gs"]["missing"] == 2
    md = (tmp_path / "r" / "report.md").read_text()
    assert "| noisy |" in md and "| noisy |" in capsys.readouterr().out
    bad = parser.parse_args(["evaluate", "--data", str(data_dir), "--out", str(out), "--views", "0"])
    with pytest.raises(GshoiError, match="--views"):
        bad.func(bad)
    assert np.isfinite(rep["methods"]["noisy"]["mean"]["psnr"])
    # --every 2: the first of the two test sequences only (s0, s1 in id order)
    args = parser.parse_args(
        ["evaluate", "--data", str(data_dir), "--tracks", "gt", "--out", str(out), "--no-render",
         "--iv-frames", "1", "--hand-gaussians", str(NUM), "--every", "2", "--quiet"]
    )  # fmt: skip
    assert args.func(args) == 0
    assert list(json.loads(out.read_text())["sequences"]) == ["s0"]


@pytest.mark.slow
def test_real_sim_adapter(data_dir):
    pytest.importorskip("mujoco")
    from sim.evaluate import track_sim_metrics as sim_metrics

    rep = evaluate_dataset(data_dir, "test", ["gt"], sim_fn=sim_metrics, render=False, config=FAST,
                           hand_gaussians=NUM, sequences=["s0"], progress=False)  # fmt: skip
    mean = rep["methods"]["gt"]["mean"]
    assert rep["methods"]["gt"]["failed"] == 0
    # The hand hovers above the sphere without holding it: the object falls (large −z displacement).
    assert mean["sim_disp_mm"] > 10.0 and 0.0 <= mean["success_6dir"] <= 1.0 and mean["sim_all6"] == 0.0
