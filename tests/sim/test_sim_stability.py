"""Grasp stability, penetration and ``gshoi sim eval`` on constructed grasps of the built-in can."""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch

from gshoi.cli.sim import register
from gshoi.data.shapes import make_shape
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.hand import OpenHand, named_pose
from sim.config import load_config
from sim.constants import METRIC_KEYS
from sim.constructed_grasp import side_grasp
from sim.render import render_scene
from sim.scene import apply_frame, build_scene, frame_states
from sim.stability import drop_test, evaluate_frame, initial_penetration

# MuJoCo comes as the ``mujoco`` fixture (tests/sim/conftest.py): every test on the constructed grasp
# needs it (through ``setup``); the CLI's argument checks run without it.

RADIUS = 0.033  # the built-in can: Ø 66 mm × 122 mm, axis z, base at z = 0
HEIGHT = 0.122


@dataclass
class Setup:
    hand: OpenHand
    cfg: object
    scene: object
    track: PoseTrack  # the constructed grasp, one frame

    def state(self, pose: torch.Tensor, trans: torch.Tensor):
        return frame_states(self.hand, pose[None], trans[None], self.track.shape)[0]


@pytest.fixture(scope="module")
def setup(tmp_path_factory, hand, mujoco) -> Setup:
    """The can, a power grasp constructed by fitting the fingers to its surface (stored as a
    one-frame track, float32 like every track) and the scene at the track's shape."""
    mesh = make_shape("cylinder")
    cfg = load_config(overrides={"object": {"cache_dir": str(tmp_path_factory.mktemp("hulls"))}})
    pose, trans = side_grasp(hand, mesh, approach="+x")
    track = PoseTrack.from_pose(hand, pose[None], trans[None], object_id="cylinder")
    return Setup(hand, cfg, build_scene(hand, mesh, track.shape, cfg), track)


@pytest.fixture(scope="module")
def firm(setup):
    state = setup.state(setup.track.pose[0], torch.from_numpy(setup.track.trans[0]))
    return state, evaluate_frame(setup.scene, state)


def _open_beside(hand, gap: float = 0.02):
    """A flat hand, palm facing the can's side, its palm keypoints ``gap`` + 20 mm from the surface."""
    from gshoi.geometry import matrix_to_axis_angle

    # Canonical fingers (+x) → world +z, palm normal (+y) → world −x (towards the can), thumb → −y.
    Rg = torch.tensor([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # columns: images of x, y, z
    pose = named_pose(hand, "open", matrix_to_axis_angle(Rg))
    trans = torch.tensor([RADIUS + gap + 0.02, 0.0, 0.0])
    return pose, trans


def _fall(cfg, t: float) -> float:
    """Free fall from rest after time t, integrated as MuJoCo does (velocity first, then position):
    ½ g t (t + dt), which tends to ½ g t² as dt → 0."""
    return 0.5 * cfg.stability.gravity * t * (t + cfg.physics.timestep)


def test_fitted_power_grasp_holds(firm):
    """Acceptance: displacement < 10 mm and at least 5 of 6 gravity directions held."""
    _state, r = firm
    assert r["finite"]
    assert r["sim_disp_mm"] < 10.0
    assert r["success_6dir"] >= 5 / 6
    held = [d for d in r["directions"].values() if d["success"]]
    assert all(d["contact"] and d["disp_mm"] < 20.0 for d in held)
    # A constructed grasp touches without deep penetration.
    assert r["pen_max_mm"] < 5.0 and r["iv_cm3"] < 2.0


def test_open_hand_beside_the_object_drops_it(setup):
    """Nothing holds the can: it falls freely (a physical law, not a threshold)."""
    cfg = setup.cfg
    r = evaluate_frame(setup.scene, setup.state(*_open_beside(setup.hand)))
    assert r["sim_disp_mm"] == pytest.approx(1e3 * _fall(cfg, cfg.stability.duration_s), rel=1e-6)
    assert r["success_6dir"] == 0.0
    assert r["pen_max_mm"] == 0.0 and r["iv_cm3"] == 0.0
    assert not r["directions"]["-z"]["contact"]


def test_pose_pushed_10mm_into_the_object_reports_penetration(setup, firm):
    pose, trans = setup.track.pose[0], torch.from_numpy(setup.track.trans[0])
    pushed = trans - torch.tensor([0.010, 0.0, 0.0])  # the palm 10 mm further into the can
    pen = initial_penetration(setup.scene, setup.state(pose, pushed))
    assert pen["pen_max_mm"] > 5.0
    assert pen["iv_cm3"] > firm[1]["iv_cm3"] + 1.0
    assert pen["pen_contacts"] > 0 and 0 < pen["pen_mean_mm"] <= pen["pen_max_mm"]


def test_penetration_depth_of_a_known_overlap(setup):
    """A flat palm pressed a known depth into the can's side: the deepest contact is that depth."""
    pose, trans = _open_beside(setup.hand, gap=0.0)
    base = initial_penetration(setup.scene, setup.state(pose, trans))["pen_max_mm"]
    deeper = trans - torch.tensor([0.006, 0.0, 0.0])
    pen = initial_penetration(setup.scene, setup.state(pose, deeper))["pen_max_mm"]
    assert pen - base == pytest.approx(6.0, abs=0.5)


def test_gravity_direction_is_the_object_frames(setup, mujoco):
    """With no hand near it, the object falls along the requested gravity direction."""
    cfg, scene = setup.cfg, setup.scene
    state = setup.state(*_open_beside(setup.hand, gap=0.3))
    data = mujoco.MjData(scene.model)
    r = drop_test(scene, state, (0.0, 1.0, 0.0), duration=0.2, data=data)
    com = data.xipos[scene.object_body]
    expected = _fall(cfg, 0.2)
    np.testing.assert_allclose(com - [0.0, 0.0, HEIGHT / 2], [0.0, expected, 0.0], atol=1e-9)
    assert r["disp_mm"] == pytest.approx(expected * 1e3, rel=1e-6)


def _parser():
    parser = argparse.ArgumentParser(prog="gshoi")
    register(parser.add_subparsers(dest="command", required=True))
    return parser


def test_sim_eval_cli_writes_the_report_with_workers(setup, firm, tmp_path, capsys):
    """Two frames (the firm grasp, then the open hand) in two worker processes: a fresh scene in
    other processes gives bit-identical numbers to the in-process evaluation (fixed seeds, no
    hidden state)."""
    hand, cfg, grasp = setup.hand, setup.cfg, setup.track
    op, ot = _open_beside(hand)
    pose = torch.stack([grasp.pose[0], op])
    trans = torch.stack([torch.from_numpy(grasp.trans[0]), ot])
    track = PoseTrack.from_pose(hand, pose, trans, object_id="cylinder")
    path = track.save(tmp_path / "track.npz")
    out = tmp_path / "report.json"
    argv = ["sim", "eval", "--object", "shape:cylinder", "--track", str(path), "--workers", "2"]
    argv += ["--out", str(out)]
    argv += ["--cache-dir", str(cfg.object.cache_dir), "--no-progress"]
    args = _parser().parse_args(argv)
    args.argv = argv
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    for key in METRIC_KEYS:
        assert key in printed
    report = json.loads(out.read_text())
    assert report["command"].startswith("gshoi sim eval")
    assert report["versions"]["mujoco"] not in ("", "not installed")
    assert [f["frame"] for f in report["frames"]] == [0, 1]
    for key in METRIC_KEYS:
        assert set(report["aggregate"][key]) == {"mean", "std", "max"}
    f0, f1 = report["frames"]
    for key in METRIC_KEYS:
        assert f0[key] == firm[1][key], key
    assert f0["directions"] == json.loads(json.dumps(firm[1]["directions"]))
    assert f1["success_6dir"] == 0.0
    assert report["counts"]["frames"] == 2 and report["counts"]["all_six_succeed"] == (
        firm[1]["success_6dir"] == 1
    )
    assert report["aggregate"]["sim_disp_mm"]["max"] == pytest.approx(f1["sim_disp_mm"])
    assert report["settings"]["voxel_pitch_mm"] == cfg.penetration.voxel_pitch_mm

    last = tmp_path / "last.json"
    argv = ["sim", "eval", "--object", "shape:cylinder", "--track", str(path), "--frames", "last"]
    argv += ["--out", str(last)]
    args = _parser().parse_args([*argv, "--cache-dir", str(cfg.object.cache_dir), "--no-progress"])
    assert args.func(args) == 0
    assert [f["frame"] for f in json.loads(last.read_text())["frames"]] == [1]


def test_sim_eval_cli_user_errors(hand, tmp_path):
    track = PoseTrack.from_pose(hand, named_pose(hand, "open")[None], torch.zeros(1, 3))
    path = track.save(tmp_path / "t.npz")
    base = [
        "sim",
        "eval",
        "--object",
        "shape:cylinder",
        "--track",
        str(path),
        "--out",
        str(tmp_path / "r.json"),
    ]
    base += ["--cache-dir", str(tmp_path)]
    for extra, match in (
        (["--frames", "7"], "outside"),
        (["--frames", "first"], "all"),
        (["--workers", "0"], "workers"),
    ):
        args = _parser().parse_args(base + extra)
        with pytest.raises(GshoiError, match=match):
            args.func(args)
    args = _parser().parse_args(
        ["sim", "eval", "--object", "no_such_shape", "--track", str(path), "--out", "x.json"]
    )
    with pytest.raises(GshoiError, match="shape:NAME"):
        args.func(args)


def test_picture_without_gl_uses_the_numpy_renderer(setup, firm, tmp_path, mujoco):
    from PIL import Image

    scene = setup.scene
    data = mujoco.MjData(scene.model)
    apply_frame(scene, data, firm[0])
    path, backend = render_scene(scene, data, tmp_path / "grasp.png", size=96, backends=())
    assert backend == "numpy"
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert img.shape == (96, 3 * 96, 3)  # the three default views side by side
    blue = (img[..., 2] > img[..., 0] + 40).sum()  # the object
    skin = ((img[..., 0] > img[..., 2] + 30) & (img[..., 0] > 100)).sum()  # the hand
    assert blue > 200 and skin > 200
    assert math.isfinite(float(img.mean()))
