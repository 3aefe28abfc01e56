"""The MuJoCo LEAP hand (sim/leap_hand.py): the scene loads, steps and stays finite; its
kinematics agree with the chain model's; commanded angles are reached; contacts per finger;
torque off; the video writer (sim/video.py)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from hardware.robots.chain import load_robot_spec
from hardware.robots.leap_hand import LEAP_YAML, leap_hand

#: A sphere (shape:sphere, radius 38 mm, base at z = 0) in front of the palm: clear of the flat
#: hand, in the path of the flexing index/middle/ring fingers.
SPHERE_POSE = np.array([[1, 0, 0, 0.16], [0, 1, 0, 0.06], [0, 0, 1, -0.0375], [0, 0, 0, 1.0]])


@pytest.fixture(scope="module")
def spec():
    return load_robot_spec(LEAP_YAML)


@pytest.fixture(scope="module")
def hand_model(mujoco, spec):
    from sim.leap_hand import build_leap_model

    return build_leap_model(spec)


@pytest.fixture(scope="module")
def sphere_model(mujoco, spec):
    from sim.leap_hand import build_leap_model

    return build_leap_model(spec, "shape:sphere", SPHERE_POSE)


def _sim(lm):
    from sim.leap_hand import LeapHandSim

    return LeapHandSim(lm, leap_hand().joint_names)


@pytest.mark.parametrize("which", ["hand_model", "sphere_model"])
def test_every_scene_loads_steps_and_stays_finite(which, request):
    lm = request.getfixturevalue(which)
    sim = _sim(lm)
    assert lm.model.nu == 16 and len(lm.chain_names) == 4
    rng = np.random.default_rng(0)
    lo, hi = sim.lower, sim.upper
    sim.reset(np.zeros(16))
    sim.set_torque(True)
    for _ in range(20):  # random targets, 0.05 s each: 500 steps through contacts and limits
        sim.set_target(rng.uniform(lo, hi))
        sim.advance(0.05)
        assert sim.finite()
    q, v, tau = sim.state()
    assert sim.steps == 500 and np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(tau).all()
    assert np.all(q >= lo - 0.05) and np.all(q <= hi + 0.05)  # joint ranges hold (soft limits)
    assert np.all(np.abs(tau) <= sim.config.torque_limit + 1e-9)


def test_fingertips_agree_with_the_chain_forward_kinematics(hand_model):
    """MuJoCo's FK of the MJCF built from the YAML vs hardware/robots/chain.py's product of
    exponentials, at random angles inside the limits."""
    chain = leap_hand()
    sim = _sim(hand_model)
    rng = np.random.default_rng(1)
    for _ in range(25):
        q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1])
        sim.reset(q)
        np.testing.assert_allclose(sim.fingertips(), chain.fingertips(q)[0], atol=1e-9)
    sim.reset(np.zeros(16))  # and the flat hand matches the YAML's rest tips
    np.testing.assert_allclose(sim.fingertips(), chain.rest_tips, atol=1e-12)
    assert hand_model.chain_names == chain.chain_names


def test_joint_limits_and_actuators_come_from_the_yaml(hand_model, spec):
    by_name = {j.name: j.limits for c in spec.chains for j in c.joints}
    sim = _sim(hand_model)
    for k, name in enumerate(sim.joint_names):
        assert (sim.lower[k], sim.upper[k]) == pytest.approx(by_name[name])
    np.testing.assert_allclose(
        hand_model.model.actuator_ctrlrange[sim._act], np.stack([sim.lower, sim.upper], 1)
    )


def test_commanded_angles_are_reached_when_nothing_is_in_the_way(hand_model):
    chain = leap_hand()
    sim = _sim(hand_model)
    rng = np.random.default_rng(2)
    sim.reset(np.zeros(16))
    sim.set_torque(True)
    for _ in range(3):
        q = rng.uniform(chain.limits[:, 0], chain.limits[:, 1]) * 0.8
        sim.set_target(q)
        for _ in range(40):
            sim.advance(0.025)  # 1 s in control-rate chunks
        assert np.abs(sim.state()[0] - q).max() < 2e-3


def test_contacts_are_reported_per_finger_and_block_the_finger(sphere_model):
    sim = _sim(sphere_model)
    names = leap_hand().joint_names
    sim.reset(np.zeros(16))
    assert np.all(sim.contact_depths() == 0) and np.all(sim.contact_forces() == 0)  # flat: clear
    sim.set_torque(True)
    q = np.zeros(16)
    for j in ("middle_mcp", "middle_pip", "middle_dip"):
        q[names.index(j)] = 1.2  # curl the middle finger (on the sphere's centreline) into it
    sim.set_target(q)
    for _ in range(40):
        sim.advance(0.025)
    depth, force = sim.contact_depths(), sim.contact_forces()  # index, middle, ring, thumb
    assert depth[1] > 0 and depth[0] == depth[2] == depth[3] == 0
    # the finger presses with its actuators' torque (0.4 N·m over a ~0.1 m lever: ~1-4 N)
    assert 0.2 < force[1] < 20 and force[0] == force[2] == force[3] == 0
    assert sim.finite()
    err = np.abs(sim.state()[0] - q)[[names.index("middle_mcp"), names.index("middle_pip")]]
    assert err.max() > 0.2  # the sphere stops the finger short of its target


def test_torque_off_makes_the_fingers_limp(hand_model):
    sim = _sim(hand_model)
    sim.reset(np.zeros(16))
    sim.set_torque(False)
    sim.set_target(np.full(16, 0.5))
    for _ in range(10):
        sim.advance(0.05)
    q, _, tau = sim.state()
    assert np.all(tau == 0) and np.abs(q).max() < 1e-3  # no actuation: the target does nothing
    sim.set_torque(True)
    for _ in range(10):
        sim.advance(0.05)
    assert np.abs(sim.state()[0] - 0.5).max() < 0.01
    assert sim.advance(5.0) == round(sim.config.max_lag_s / sim.timestep)  # a long gap is capped
    assert sim.lag_s == pytest.approx(5.0 - sim.config.max_lag_s)


def test_video_writes_a_gif_of_the_motion_without_blocking(sphere_model, tmp_path):
    from PIL import Image

    from sim import constants as C
    from sim.video import SimVideo

    sim = _sim(sphere_model)
    sim.reset(np.zeros(16))
    sim.set_torque(True)
    video = SimVideo(sphere_model.model, tmp_path / "run.gif", fps=10, size=(96, 72), camera=C.LEAP_CAMERA)
    for k in range(40):  # 2 s of motion, offered at 20 Hz of which 10 Hz are due
        sim.set_target(np.full(16, 0.04 * k))
        sim.advance(0.05)
        video.offer(0.05 * k, sim.snapshot)
    stats = video.close()
    if stats["error"] and "unavailable" in stats["error"]:
        pytest.skip(f"no offscreen GL here: {stats['error']}")
    assert stats["offered"] == 20 and stats["rendered"] + stats["dropped"] == 20 and stats["rendered"] >= 2
    with Image.open(tmp_path / "run.gif") as im:
        assert im.n_frames == stats["rendered"] and im.size == (96, 72)
        im.seek(0)
        first = np.asarray(im.convert("RGB"), dtype=np.float64)
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"), dtype=np.float64)
    assert np.abs(first - last).mean() > 1.0  # the hand moved between the first and last frame


def test_video_writes_an_mp4_that_decodes_to_every_rendered_frame(sphere_model, tmp_path):
    av = pytest.importorskip("av")
    from sim import constants as C
    from sim.video import SimVideo

    sim = _sim(sphere_model)
    sim.reset(np.zeros(16))
    sim.set_torque(True)
    path = tmp_path / "run.mp4"
    video = SimVideo(sphere_model.model, path, fps=10, size=(96, 72), camera=C.LEAP_CAMERA, block=True)
    for k in range(16):  # 1.6 s offered at 10 Hz, every one due and kept (block)
        sim.set_target(np.full(16, 0.08 * k))
        sim.advance(0.1)
        video.offer(0.1 * k, sim.snapshot)
    stats = video.close()
    if stats["error"] and "unavailable" in stats["error"]:
        pytest.skip(f"no offscreen GL here: {stats['error']}")
    assert stats["rendered"] == 16 and stats["written"]
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert stream.codec_context.name == "h264"
        frames = list(container.decode(stream))
        pts = [float(f.pts * f.time_base) for f in frames]
        rgb = [f.to_ndarray(format="rgb24").astype(np.float64) for f in frames]
    assert len(frames) == 16 and all(f.width == 96 and f.height == 72 for f in frames)
    assert pts == pytest.approx([0.1 * k for k in range(16)], abs=1e-6)  # the run's times
    assert np.abs(rgb[0] - rgb[-1]).mean() > 1.0  # the hand moved


def test_mp4_video_needs_pyav_and_even_sizes(hand_model, tmp_path, monkeypatch):
    from gshoi.errors import GshoiError
    from sim.video import SimVideo, check_video_path

    pytest.importorskip("av")
    assert check_video_path(tmp_path / "a.mp4").suffix == ".mp4"
    with pytest.raises(GshoiError, match="even width and height"):
        SimVideo(hand_model.model, tmp_path / "a.mp4", size=(65, 48))
    monkeypatch.setitem(sys.modules, "av", None)  # as if the extra were not installed
    with pytest.raises(GshoiError, match=r"pip install 'gshoi\[video\]'"):
        check_video_path(tmp_path / "a.mp4")


def test_video_path_checks(tmp_path):
    from gshoi.errors import GshoiError
    from sim.video import check_video_path

    assert check_video_path(tmp_path / "a.gif").suffix == ".gif"
    for bad in (tmp_path / "a.avi", tmp_path / "missing" / "a.gif"):
        with pytest.raises(GshoiError):
            check_video_path(bad)


def test_blocking_video_keeps_every_due_frame(hand_model, tmp_path):
    """Stepped replays (no deadline) offer with block=True: nothing is dropped."""
    from sim.video import SimVideo

    sim = _sim(hand_model)
    sim.reset(np.zeros(16))
    video = SimVideo(hand_model.model, tmp_path / "r.gif", fps=100, size=(32, 24), block=True)
    for k in range(12):
        video.offer(0.01 * k, sim.snapshot)
    stats = video.close()
    if stats["error"] and "unavailable" in stats["error"]:
        pytest.skip(f"no offscreen GL here: {stats['error']}")
    assert stats["offered"] == stats["rendered"] == 12 and stats["dropped"] == 0
