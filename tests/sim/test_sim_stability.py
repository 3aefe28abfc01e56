"""Grasp stability, penetration and ``gshoi sim eval`` on constructed grasps of the built-in can."""

from __future__ import annotations

import argparse
import copy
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
from sim.constants import METRIC_KEYS, SIX_DIRECTIONS
from sim.constructed_grasp import side_grasp
from sim.render import render_scene
from sim.scene import apply_frame, build_scene, frame_states
from sim.stability import drop_test, evaluate_frame, initial_penetration, settle, six_direction_test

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


# -- the settle-then-test criterion ------------------------------------------------------


def _with_stability(scene, **changes):
    """The same compiled scene with other stability settings (they are read at run time only)."""
    out = copy.copy(scene)
    out.config = copy.deepcopy(scene.config)
    for k, v in changes.items():
        setattr(out.config.stability, k, v)
    return out


def _steps(scene, seconds: float) -> int:
    return round(seconds / scene.model.opt.timestep)


@dataclass
class Box:
    """A 5 × 4 × 8 cm box (base at z = 0) held by a constructed side grasp, in a light (500 kg/m³,
    80 g) and a heavy (2 000 kg/m³, 320 g) version: same geometry, same grasp."""

    light: object
    heavy: object
    state: object


@pytest.fixture(scope="module")
def box(setup, tmp_path_factory) -> Box:
    import trimesh

    hand = setup.hand
    mesh = trimesh.creation.box(extents=(0.05, 0.04, 0.08))
    mesh.apply_translation([0.0, 0.0, 0.04])
    pose, trans = side_grasp(hand, mesh, approach="+x")
    track = PoseTrack.from_pose(hand, pose[None], trans[None], object_id="box")
    cache = str(tmp_path_factory.mktemp("box_hulls"))
    scenes = [
        build_scene(
            hand, mesh, track.shape, load_config(overrides={"object": {"cache_dir": cache, "density": rho}})
        )
        for rho in (500.0, 2000.0)
    ]
    state = frame_states(hand, track.pose.numpy(), track.trans, track.shape)[0]
    return Box(scenes[0], scenes[1], state)


def test_settle_criterion_is_the_default_and_checked(setup):
    assert load_config().stability.criterion == "settle"
    bad = _with_stability(setup.scene, criterion="relax")
    with pytest.raises(GshoiError, match="relax"):
        six_direction_test(bad, setup.state(*_open_beside(setup.hand, gap=0.3)))


def test_settle_falling_case_fails_everything_and_stops_early(setup):
    """The hand far from the can: the gravity-free settle leaves it exactly where it was (no force
    acts on it) and untouched, so every direction fails without being simulated; the full-length
    runs (no early abort) fall freely from the settled pose and give the same verdicts."""
    scene, cfg = setup.scene, setup.cfg
    state = setup.state(*_open_beside(setup.hand, gap=0.3))
    fast = six_direction_test(scene, state)
    assert fast["criterion"] == "settle"
    s = fast["settle"]
    assert not s["ok"] and not s["contact"] and s["settle_disp_mm"] == pytest.approx(0.0, abs=1e-9)
    assert s["steps"] == _steps(scene, cfg.stability.settle_s)
    assert fast["success_6dir"] == 0.0
    assert all(r["steps"] == 0 and not r["success"] for r in fast["directions"].values())
    assert fast["steps"] == s["steps"]
    full = six_direction_test(scene, state, early_abort=False)
    T = cfg.stability.duration_s
    for name, r in full["directions"].items():
        assert r["steps"] == _steps(scene, T) and not r["success"], name
        if name != "+x":  # +x falls onto the hand, 0.3 m away on that side
            assert r["disp_mm"] == pytest.approx(1e3 * _fall(cfg, T), rel=1e-6), name
    assert full["steps"] == s["steps"] + 6 * _steps(scene, T)


def test_settle_held_box_passes_six_of_six(box):
    """Two opposed sides of a light box clamped by palm and fingers: it holds in every direction,
    each measured from the settled pose, and early abort never cuts a holding run short."""
    st = box.light.config.stability
    r = six_direction_test(box.light, box.state)
    assert r["success_6dir"] == 1.0 and r["settle"]["ok"]
    assert 0.0 < r["settle"]["settle_disp_mm"] < st.max_settle_disp_mm
    for name, d in r["directions"].items():
        assert d["steps"] == _steps(box.light, st.duration_s) and d["aborted"] is None, name
        assert d["contact"] and d["contact_held"] and d["peak_disp_mm"] < st.success_disp_mm, name
    full = six_direction_test(box.light, box.state, early_abort=False)
    assert full["directions"] == r["directions"]


def test_heavy_box_slips_and_early_abort_stops_at_the_limit(box):
    """The same grip on a box four times heavier: the settle (no gravity) still holds it, but it slips
    out in some directions. Early abort ends those runs at the first step past the displacement
    limit, long before the full duration, and gives
    the verdicts of the full-length runs."""
    scene = box.heavy
    st = scene.config.stability
    full_steps = _steps(scene, st.duration_s)
    fast = six_direction_test(scene, box.state)
    full = six_direction_test(scene, box.state, early_abort=False)
    assert fast["settle"]["ok"]
    assert 0.0 < fast["success_6dir"] < 1.0
    assert fast["success_6dir"] == full["success_6dir"]
    failed = [n for n, r in fast["directions"].items() if not r["success"]]
    assert failed
    for name in failed:
        r, f = fast["directions"][name], full["directions"][name]
        assert not f["success"]
        assert r["aborted"] == "displacement" and r["peak_disp_mm"] > st.success_disp_mm
        assert r["steps"] < full_steps // 4, name
        assert f["steps"] == full_steps and f["disp_mm"] > 100.0  # it really falls out
    assert fast["steps"] < 0.7 * full["steps"]
    # The run stops at the step that sees the first state past the limit (each step checks the
    # state it started from): the state after n - 1 steps is past it, the one after n - 2 is not.
    name = failed[0]
    direction = dict(SIX_DIRECTIONS)[name]
    n = fast["directions"][name]["steps"]
    for k, within in ((n - 2, True), (n - 1, False)):
        one = _one_direction(scene, box.state, direction, k)
        assert (one["peak_disp_mm"] <= st.success_disp_mm) == within, k


def _one_direction(scene, state, direction, steps: int) -> dict:
    """A full-length (no abort) settle-criterion run of ``steps`` steps in one direction."""
    import mujoco

    from sim.stability import _set_gravity, _simulate

    d = mujoco.MjData(scene.model)
    settle(scene, state, d)
    _set_gravity(scene, direction)
    mujoco.mj_forward(scene.model, d)
    return _simulate(scene, d, steps, d.xipos[scene.object_body].copy(), abort=False)


def test_min_rate_stops_the_test_once_out_of_reach(box):
    scene = box.heavy
    every = six_direction_test(scene, box.state)
    names = [n for n, _ in SIX_DIRECTIONS]
    first_fail = next(i for i, n in enumerate(names) if not every["directions"][n]["success"])
    strict = six_direction_test(scene, box.state, min_rate=1.0)
    assert strict["stopped_early"] == (first_fail < 5)
    for i, n in enumerate(names):
        r = strict["directions"][n]
        if i <= first_fail:
            assert r == every["directions"][n], n
        else:
            assert r["steps"] == 0 and r["skipped"] and not r["success"], n
    assert strict["success_6dir"] < 1.0 and strict["steps"] < every["steps"]
    # A rate the grasp reaches never stops it.
    reach = six_direction_test(scene, box.state, min_rate=every["success_6dir"])
    assert not reach["stopped_early"] and reach["directions"] == every["directions"]


def test_release_fails_what_only_the_settling_moved(setup, firm):
    """With a 2 mm tolerance, the flexion squeeze alone (gravity off) moves the can further than
    that, so the release criterion fails every direction; measured from the settled pose the can
    holds in all."""
    scene = _with_stability(setup.scene, success_disp_mm=2.0)
    scene.config.hand.squeeze = "flexion"  # read at run time (apply_frame), like the stability settings
    state = firm[0]
    release = six_direction_test(scene, state, criterion="release")
    settled = six_direction_test(scene, state, criterion="settle")
    assert settled["settle"]["settle_disp_mm"] > 2.0
    assert release["success_6dir"] == 0.0
    assert all(r["disp_mm"] > 2.0 and r["contact"] for r in release["directions"].values())
    assert settled["success_6dir"] == 1.0


def test_release_criterion_is_the_old_test(setup, firm):
    """criterion release (argument or config) runs each direction from the release pose: exactly
    :func:`drop_test` per direction, success = displacement below the limit and still touching."""
    scene, state = setup.scene, firm[0]
    by_arg = six_direction_test(scene, state, criterion="release")
    by_cfg = six_direction_test(_with_stability(scene, criterion="release"), state)
    assert by_arg["settle"] is None and by_arg["directions"] == by_cfg["directions"]
    limit = scene.config.stability.success_disp_mm
    for name, direction in SIX_DIRECTIONS:
        ref = drop_test(scene, state, direction)
        got = by_arg["directions"][name]
        assert {k: got[k] for k in ref} == ref
        assert got["success"] == (ref["finite"] and ref["disp_mm"] < limit and ref["contact"])


def test_settle_disp_in_the_frame_report(setup, firm):
    _state, r = firm
    assert r["criterion"] == "settle" and r["settle_ok"]
    assert 0.0 < r["settle_disp_mm"] < setup.cfg.stability.max_settle_disp_mm
    # A settle that moves the object more than allowed fails every direction.
    tight = _with_stability(setup.scene, max_settle_disp_mm=0.5 * r["settle_disp_mm"])
    t = six_direction_test(tight, firm[0])
    assert not t["settle"]["ok"] and t["success_6dir"] == 0.0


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


def test_contact_check_tells_hand_object_contacts_from_others(mujoco):
    """A scene with a floor: the object resting on it is in contact, but not with the hand, until
    the hand's sphere is moved onto it. (gshoi's own scenes can only make hand-object contacts.)"""
    from types import SimpleNamespace

    from sim.stability import _contact_pairs, _touching

    xml = """<mujoco><worldbody><geom name="floor" type="plane" size="1 1 0.1"/>
      <body name="object" pos="0 0 0.05"><freejoint/>
        <geom name="box" type="box" size="0.05 0.05 0.05"/></body>
      <body name="hand" mocap="true" pos="0 0 0.3"><geom name="ball" type="sphere" size="0.02"/></body>
      </worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    scene = SimpleNamespace(model=m, object_geoms=np.array([1]), hand_geoms=np.array([2]))
    pairs = _contact_pairs(scene)
    assert pairs is not None  # the floor touches the object
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert d.ncon > 0 and not _touching(pairs, d)
    d.mocap_pos[0] = [0.0, 0.0, 0.115]  # the ball 5 mm into the box's top
    mujoco.mj_forward(m, d)
    assert _touching(pairs, d)


def test_grasp_filter_stops_early_on_a_failing_track(setup, firm):
    """six_direction_filter passes min_rate through: a track whose hand misses the can costs only the
    settle; the constructed grasp runs the settle and all six directions in full, and passes."""
    from sim.grasp_filter import six_direction_filter

    hand, cfg = setup.hand, setup.cfg
    accept = six_direction_filter(make_shape("cylinder"), hand, config=cfg)
    pose, trans = _open_beside(hand, gap=0.3)
    miss = accept(PoseTrack.from_pose(hand, pose[None], trans[None], object_id="cylinder"))
    settle_steps = round(cfg.stability.settle_s / cfg.physics.timestep)
    assert not miss["success"] and miss["directions"] == 0.0 and miss["steps"] == settle_steps
    held = accept(setup.track)
    full = settle_steps + 6 * round(cfg.stability.duration_s / cfg.physics.timestep)
    assert held["success"] and held["directions"] == 1.0 and held["steps"] == full
    assert held["settle_disp_mm"] == pytest.approx(firm[1]["settle_disp_mm"])
    assert held["disp_mm"] < cfg.stability.success_disp_mm
