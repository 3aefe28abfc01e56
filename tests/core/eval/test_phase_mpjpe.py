"""Per-phase MPJPE (GT tracks of format version 2 label their frames' phases)."""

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
from gshoi.errors import ShapeError
from gshoi.eval.dataset import evaluate_dataset, hand_gaussians_for, phase_table
from gshoi.eval.metrics import MetricConfig, mpjpe_per_phase
from gshoi.gaussians.synthetic import synthetic_object_gaussians

FAST = MetricConfig(views=1, size=32, render_frames=1, iv_frames=1, iv_pitch_mm=4.0, render=False)
NUM = 300
#: frames 0..7: unknown, approach, close, hold x3, move, release
PHASE = np.array([-1, 0, 1, 2, 2, 2, 3, 4], np.int8)


def _pair(hand, phase):
    """GT over the sphere and a prediction off by 20 mm on frame 0 and by 10 mm on the hold frames."""
    F = len(PHASE)
    pose = torch.zeros(F, 16, 3)
    pose[:, 1:, 2] = 0.2
    trans = torch.tensor([0.0, 0.0, 0.09]).expand(F, 3).clone()
    gt = PoseTrack.from_pose(hand, pose, trans, object_id="sphere-0", phase=phase)
    off = trans.clone()
    off[0, 0] += 0.02
    off[3:6, 1] += 0.01
    return gt, PoseTrack.from_pose(hand, pose, off, object_id="sphere-0")


def test_mpjpe_per_phase_known_offsets(hand):
    gt, pred = _pair(hand, PHASE)
    got = mpjpe_per_phase(pred.keypoints, gt.keypoints, gt.phase)
    assert list(got) == ["approach", "close", "hold", "move", "release"]  # the unknown frame in none
    assert got["hold"] == pytest.approx(10.0, abs=1e-3)
    assert max(got[k] for k in ("approach", "close", "move", "release")) == pytest.approx(0.0, abs=1e-3)
    only = mpjpe_per_phase(pred.keypoints, gt.keypoints, np.where(PHASE == 2, 2, -1))
    assert list(only) == ["hold"]  # only the phases present
    assert mpjpe_per_phase(pred.keypoints, gt.keypoints, None) == {}
    with pytest.raises(ShapeError, match="phase labels"):
        mpjpe_per_phase(pred.keypoints, gt.keypoints, PHASE[:3])


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds_phase")
    hand = hand_gaussians_for("right", NUM).hand
    mesh = make_shape("sphere")
    w = DatasetWriter(root, preset="test")
    w.add_object(
        "sphere-0", mesh, synthetic_object_gaussians(mesh, n_surface=300, n_interior=30), split="test"
    )
    gt, pred = _pair(hand, PHASE)
    w.add_sequence("labelled", "sphere-0", gt, pred)
    gt1, pred1 = _pair(hand, None)
    w.add_sequence("unlabelled", "sphere-0", gt1, pred1)
    w.write_manifest()
    return root


def test_report_has_phases_only_where_labelled(data_dir, tmp_path, capsys):
    rep = evaluate_dataset(
        data_dir, "test", ["gt", "noisy"], config=FAST, hand_gaussians=NUM, render=False, progress=False
    )
    seq = rep["sequences"]
    assert seq["labelled"]["tracks"]["noisy"]["mpjpe_mm_hold"] == pytest.approx(10.0, abs=1e-3)
    assert seq["labelled"]["tracks"]["noisy"]["mpjpe_mm"] == pytest.approx((20 + 3 * 10) / 8, abs=1e-3)
    assert not any(k.startswith("mpjpe_mm_") for k in seq["unlabelled"]["tracks"]["noisy"])
    ph = rep["methods"]["noisy"]["phases"]
    assert list(ph) == ["approach", "close", "hold", "move", "release"]
    assert ph["hold"]["mpjpe_mm"] == pytest.approx(10.0, abs=1e-3) and ph["hold"]["sequences"] == 1
    assert ph["approach"]["mpjpe_mm"] == pytest.approx(0.0, abs=1e-3)
    table = phase_table(rep)
    assert "| noisy | 6.25 | 0.00 | 0.00 | 10.00 | 0.00 | 0.00 | 2 |" in table  # both 6.25 overall

    one = evaluate_dataset(data_dir, "test", ["noisy"], config=FAST, hand_gaussians=NUM, render=False,
                           sequences=["unlabelled"], progress=False)  # fmt: skip
    assert "phases" not in one["methods"]["noisy"] and phase_table(one) == ""

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    out = tmp_path / "report.json"
    argv = ["evaluate", "--data", str(data_dir), "--tracks", "gt,noisy", "--out", str(out), "--no-render",
            "--iv-frames", "1", "--hand-gaussians", str(NUM), "--quiet"]  # fmt: skip
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    assert json.loads(out.read_text())["methods"]["noisy"]["phases"]["hold"]["sequences"] == 1
    printed = capsys.readouterr().out
    assert "MPJPE per phase" in printed and "| noisy | 6.25 | 0.00 | 0.00 | 10.00 |" in printed
    assert "MPJPE per phase" in (tmp_path / "report.md").read_text()
