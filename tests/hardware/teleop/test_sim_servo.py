"""``--servo sim``: the MuJoCo LEAP hand behind the servo interface (hardware/servo/plant.py) keeps
the interface's safety, reaches its commands, turns torque off; and glove emulator → ``gshoi
teleop --servo sim`` with the object in the scene, force feedback on the glove and a video."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hardware.emulators.faults import LEAP_HAND_CONFIG
from hardware.servo.config import load_servo_config

HAND = load_servo_config(LEAP_HAND_CONFIG)
SPHERE_POSE = "0.16,0.06,-0.0375,0,0,0"  # shape:sphere in front of the palm, in the fingers' path


@pytest.fixture
def sim_hand(mujoco):
    from gshoi.cli.teleop import make_sim_plant
    from hardware.servo.plant import PlantServoHand

    now = [0.0]
    hand = PlantServoHand(HAND, make_sim_plant(HAND), clock=lambda: now[0])
    return hand, now


def test_sim_servo_keeps_the_servo_safety_and_reaches_its_commands(sim_hand):
    hand, now = sim_hand
    with hand:
        assert hand.torque_enabled and hand.plant.torque
        goal = 0.5 * (HAND.lower + HAND.upper)
        sent = []
        for _ in range(120):  # 1 s at 120 Hz
            now[0] += 1 / 120
            sent.append(hand.send(goal))
        sent = np.array(sent)
        steps = np.abs(np.diff(np.vstack([np.zeros(16), sent]), axis=0))
        assert steps.max() <= HAND.max_step_rad + 1e-12  # the per-step cap held
        np.testing.assert_allclose(sent[-1], goal)
        now[0] += 0.5
        assert np.abs(hand.read().position - goal).max() < 5e-3  # the simulated joints got there
        over = hand.send(HAND.upper + 1.0)  # beyond the limits: clipped (and capped)
        assert np.all(over <= HAND.upper + 1e-12)
        held = hand.send(np.full(16, math.nan))  # NaN: held
        np.testing.assert_array_equal(held, over)
        for _ in range(30):
            now[0] += 1 / 120
            hand.send(HAND.upper + 1.0)
        now[0] += 0.5
        q = hand.read().position
        assert np.all(q <= HAND.upper + 0.02)  # the plant never went past the limits either
        stats = hand.stats()
        assert stats["clipped"] >= 1 and stats["nonfinite_rejected"] == 1 and stats["plant"] == "LeapHandSim"
    assert not hand.torque_enabled and not hand.plant.torque  # torque off on exit
    sim = hand.plant
    sim.advance(0.2)
    assert np.all(sim.state()[2] == 0)


def test_open_servo_sim_needs_the_injected_plant(mujoco):
    from gshoi.cli.teleop import make_sim_plant
    from gshoi.errors import GshoiError
    from hardware.servo.factory import open_servo
    from hardware.servo.plant import PlantServoHand
    from hardware.servo.sim import SimServoHand

    with pytest.raises(GshoiError, match="sim-kinematic"):
        open_servo("sim", HAND)
    assert isinstance(open_servo("sim", HAND, make_plant=make_sim_plant), PlantServoHand)
    assert isinstance(open_servo("sim-kinematic", HAND), SimServoHand)


def test_glove_to_sim_with_object_force_feedback_and_video(pyserial, mujoco, tmp_path):
    from test_haptics import ff_lines

    from gshoi.cli.main import main
    from hardware.emulators.glove import GloveEmulator, sine_script

    stats_path, video = tmp_path / "s.json", tmp_path / "run.gif"
    with GloveEmulator(sine_script(1.5), rate=100) as glove:
        rc = main(
            ["teleop", "--tracker", glove.spec, "--servo", "sim", "--object", "shape:sphere"]
            + ["--object-pose", SPHERE_POSE, "--force-feedback", "--seconds", "4", "--quiet"]
            + ["--video", str(video), "--video-fps", "5", "--video-size", "64x48", "--stats", str(stats_path)]
        )
        assert rc == 0
        received = bytes(glove.received)
    stats = json.loads(stats_path.read_text())
    assert stats["servo"]["plant"] == "LeapHandSim" and not stats["torque_enabled_at_end"]
    assert stats["ticks_by_state"]["track"] > 20 and stats["observer_errors"] == 0
    ff = stats["force_feedback"]
    lines = np.array(ff_lines(received))
    assert len(lines) == ff["writes"] and ff["write_errors"] == 0
    assert lines.min() >= 0 and lines.max() <= 1000
    assert lines[:, 2].max() > 0  # the simulated middle finger pressed on the sphere
    assert lines[:, 4].max() == 0  # the LEAP hand has no pinky
    assert lines[-1].tolist() == [0] * 5  # released at the end
    v = stats["video"]
    if v["error"] and "unavailable" in v["error"]:
        pytest.skip(f"no offscreen GL here: {v['error']}")
    assert v["written"] and v["rendered"] >= 2 and video.stat().st_size > 0


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--servo", "none", "--video", "x.gif"], "--servo sim"),
        (["--servo", "sim", "--video", "x.avi"], ".gif or .mp4"),
        (["--servo", "none", "--force-feedback", "--object", "shape:sphere"], "LucidGloves"),
        (["--servo", "none", "--object", "shape:nonesuch"], "unknown shape"),
        (["--servo", "none", "--object", "shape:box", "--object", "mug-0001"], "second object mesh"),
        (["--servo", "sim", "--object-pose", "1,2,nan,0,0,0"], "six numbers"),
    ],
)
def test_teleop_refuses_bad_sim_video_and_force_feedback_flags(argv, message, tmp_path, monkeypatch, capsys):
    from gshoi.cli.main import main

    monkeypatch.chdir(tmp_path)
    rc = main(["teleop", "--tracker", "synthetic:0", "--seconds", "0.1", "--quiet", *argv])
    assert rc != 0 and message in capsys.readouterr().err


def test_glove_to_mujoco_hand_with_faults_never_commands_the_plant_unsafely(pyserial, mujoco):
    """The safety property over a whole run with garbage and tracking loss mid-run: every target
    the simulated hand received was inside the limits and within the step cap of the previous."""
    import time

    from helpers import wait_until

    from gshoi.cli.teleop import make_sim_plant
    from hardware.emulators.glove import GloveEmulator, sine_script
    from hardware.servo.plant import PlantServoHand
    from hardware.teleop.config import TeleopConfig
    from hardware.teleop.loop import TeleopLoop
    from hardware.trackers.factory import open_tracker

    plant = make_sim_plant(HAND)
    received = []
    set_target = plant.set_target
    plant.set_target = lambda q: (received.append(np.array(q, dtype=np.float64)), set_target(q))
    with GloveEmulator(sine_script(0.8), rate=100, garbage_every=7) as glove:
        loop = TeleopLoop(
            open_tracker(glove.spec),
            PlantServoHand(HAND, plant),
            TeleopConfig(reengage_s=0.1, ramp_s=0.3),
            status=False,
        )
        with loop:
            assert wait_until(lambda: loop.supervisor is not None and loop.supervisor.state == "track", 10.0)
            glove.inject([b"A99999B1C1D1E1\n", b"\xff\xfe\n", b"A1B2\n"] * 5)
            time.sleep(0.3)
            glove.pause()  # tracking lost for 0.4 s: hold, then re-engage
            time.sleep(0.4)
            glove.resume()
            time.sleep(1.0)
        stats = loop.stats()
    q = np.array(received)
    assert len(q) > 100 and np.isfinite(q).all()
    assert np.all(q >= HAND.lower - 1e-12) and np.all(q <= HAND.upper + 1e-12)
    assert np.abs(np.diff(q, axis=0)).max() <= HAND.max_step_rad + 1e-9
    assert (
        stats["holds"] >= 1 and stats["tracker"]["malformed"] + stats["tracker"].get("out_of_range", 0) >= 1
    )
    assert not plant.torque and np.ptp(q[-50:], axis=0).max() > 0.1  # moving again, torque off at the end


def test_a_diverged_simulation_is_restarted_at_the_command(sim_hand, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its instability warning to ./MUJOCO_LOG.TXT
    hand, now = sim_hand
    with hand:
        goal = np.full(16, 0.3)
        for _ in range(30):
            now[0] += 1 / 120
            hand.send(goal)
        hand.plant.data.qvel[:] = np.nan  # what a blown-up step leaves behind
        now[0] += 0.05
        state = hand.read()
        assert np.isfinite(state.position).all() and hand.stats()["sim_diverged"] == 1
        np.testing.assert_allclose(state.position, hand.command, atol=1e-9)  # restarted at the command
        assert hand.plant.torque
        now[0] += 0.5
        assert np.abs(hand.read().position - goal).max() < 5e-3 and hand.stats()["sim_diverged"] == 1
