"""The control loop in stepped mode (no devices): gates, hold within one tick, exact replay, trigger."""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers import tick_steps

from gshoi.errors import GshoiError
from hardware.servo.config import load_servo_config
from hardware.servo.null import NullServoHand
from hardware.teleop.config import TeleopConfig
from hardware.teleop.denoise import TriggerDenoise
from hardware.teleop.loop import Step, TeleopLoop
from hardware.teleop.record import read_recording
from hardware.teleop.replay import steps_from_recording
from hardware.trackers.base import HandFrame

pytestmark = pytest.mark.usefixtures("one_torch_thread")
HAND = load_servo_config("configs/leap_hand.yaml")
BAD = {20: "nonfinite", 25: "low_confidence", 30: "wrong_side"}


def demo_steps(rate: float = 120.0, fps: float = 30.0) -> list[Step]:
    """The demo track's keypoints as tracker frames at 30 Hz, with three bad frames, ticked at 120 Hz."""
    from gshoi.data.track import PoseTrack

    kp = np.asarray(PoseTrack.load("gshoi/assets/demo/gt.npz").keypoints, dtype=np.float64)
    frames = []
    for i, k in enumerate(kp):
        k, conf, side = k.copy(), np.ones(21), "right"
        if BAD.get(i) == "nonfinite":
            k[8] = np.nan
        elif BAD.get(i) == "low_confidence":
            conf[:] = 0.1
        elif BAD.get(i) == "wrong_side":
            side = "left"
        frames.append(HandFrame(100.0 + i / fps, k, conf, side, "test", i + 1))
    return tick_steps(frames, rate, 100.0, int(len(kp) / fps * rate) + 1)


def run(steps, cfg=None, record=None, start=None, **kw):
    cfg = cfg or TeleopConfig(reengage_s=0.1, ramp_s=0.2)
    loop = TeleopLoop(None, NullServoHand(HAND, initial=start), cfg, record=record, status=False, **kw)
    cmds = []
    tick = loop.tick
    loop.tick = lambda s: cmds.append(tick(s)) or cmds[-1]
    stats = loop.run_stepped(steps, start_position=start)
    return np.array(cmds), stats, loop


def test_bad_frames_hold_on_their_tick_and_the_replay_sends_the_same_commands(tmp_path):
    steps = demo_steps()
    cmds, stats, _ = run(steps, record=tmp_path / "run.gstl")
    assert stats["refused_by_reason"] == {"nonfinite": 1, "low_confidence": 1, "wrong_side": 1}
    assert stats["holds"] == 3 and stats["ticks_by_state"]["track"] > 0
    rec = read_recording(tmp_path / "run.gstl")
    state = rec.ticks["state"]
    for i in BAD:  # the first tick that sees bad frame i holds the previous command
        k = next(n for n, s in enumerate(steps) if s.frame is not None and s.frame.seq == i + 1)
        assert state[k] == 3, (i, state[k])  # "hold"
        assert np.array_equal(cmds[k], cmds[k - 1])
    assert np.array_equal(rec.ticks["command"], cmds)
    cap = HAND.max_step_rad + 1e-12
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= cap)
    assert np.all(cmds >= HAND.lower - 1e-12) and np.all(cmds <= HAND.upper + 1e-12)
    # replay: the recorded ticks through the same pipeline, with the recorded settings and start
    cfg = TeleopConfig.from_dict(rec.header["config"])
    replay, _, _ = run(steps_from_recording(rec), cfg, start=np.asarray(rec.header["start_position"]))
    assert np.array_equal(replay, rec.ticks["command"])


def test_one_euro_changes_the_commands_and_stays_safe():
    off, _, _ = run(demo_steps())
    on, stats, _ = run(demo_steps(), TeleopConfig(reengage_s=0.1, ramp_s=0.2, filter="oneeuro"))
    assert stats["filter"] == "oneeuro" and not np.allclose(off, on)
    assert np.all(np.abs(np.diff(on, axis=0)) <= HAND.max_step_rad + 1e-12)


def test_trigger_eases_into_the_denoised_target_holds_it_and_releases():
    goal = np.clip(np.full(16, 0.6), HAND.lower, HAND.upper)
    calls = []

    def fn(poses, trans, fps):
        calls.append((poses.shape, trans.shape, fps))
        return goal, poses[-1], trans[-1]

    cfg = TeleopConfig(reengage_s=0.1, ramp_s=0.2, denoise="trigger", trigger_ease_s=0.2, denoise_frames=6)
    steps = demo_steps()
    steps[80].events = ("trigger",)
    steps[140].events = ("release",)
    cmds, stats, _ = run(steps, cfg, denoise_fn=fn)
    assert calls == [((6, 16, 3), (6, 3), 30.0)] and stats["trigger"]["results"] == 1
    assert np.allclose(cmds[135], goal)  # eased in and held
    assert not np.allclose(cmds[-1], goal)  # released: back on live tracking
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= HAND.max_step_rad + 1e-12)


def test_the_trigger_worker_never_blocks_the_control_thread():
    def slow(poses, trans, fps):
        time.sleep(0.4)
        return np.zeros(16), poses[-1], trans[-1]

    den = TriggerDenoise(slow, TeleopConfig(denoise="trigger"))
    try:
        for k in range(5):
            den.push(k * 0.01, np.zeros((16, 3)), np.zeros(3))
        den.trigger()
        worst = 0.0
        end = time.monotonic() + 1.5
        while time.monotonic() < end and den.phase in ("idle", "pending"):
            a = time.perf_counter()
            den.step(time.monotonic(), np.ones(16))
            worst = max(worst, time.perf_counter() - a)
            time.sleep(0.005)
        assert den.phase == "ease_in" and worst < 0.05
        assert den.stats()["denoise_ms"]["p50"] >= 400
    finally:
        den.close()


def test_online_mode_denoises_every_accepted_frame_and_survives_its_failures():
    with pytest.raises(GshoiError, match="online needs the online denoiser"):
        TeleopLoop(None, NullServoHand(HAND), TeleopConfig(denoise="online"), status=False)
    seen = []

    def online(kp, t):  # a stand-in for OnlineDenoiser.step: curls the fingertips, fails once
        seen.append(t)
        if len(seen) == 7:
            raise GshoiError("the hand is 150 mm from the object")
        out = kp.copy()
        out[[4, 8, 12, 16, 20]] += 0.3 * (kp[0] - kp[[4, 8, 12, 16, 20]])
        return out

    cfg = TeleopConfig(reengage_s=0.1, ramp_s=0.2, denoise="online")
    off, _, _ = run(demo_steps())
    on, stats, loop = run(demo_steps(), cfg, online_fn=online)
    frames = 40 - len(BAD)  # every accepted frame once, with its own time
    assert len(seen) == frames and seen == sorted(seen) and seen[0] == 100.0
    assert stats["online"]["failures"] == 1 and not np.allclose(off, on)
    # stepped: each frame is sent denoised on its own tick, the failed one as it is
    assert stats["online"]["synchronous"] and stats["online"]["applied"] == frames - 1
    assert np.all(np.abs(np.diff(on, axis=0)) <= HAND.max_step_rad + 1e-12)  # the safety layer still caps
    assert loop.times.summary()["online"]["count"] == frames


def test_the_loop_resets_the_online_denoiser_when_tracking_re_engages():
    resets = []

    class Fn:
        def __call__(self, kp, t):
            return kp

        def reset(self):
            resets.append(True)

    steps = demo_steps()
    for s in steps:  # 0.4 s without frames (frames 12..23): the watchdog holds, then re-engages
        if s.frame is not None and 12 <= s.frame.seq <= 23:
            s.frame, s.new_frames = None, []
    cfg = TeleopConfig(reengage_s=0.1, ramp_s=0.2, denoise="online")
    loop = TeleopLoop(None, NullServoHand(HAND), cfg, online_fn=Fn(), status=False)
    warm_resets = []
    retarget_reset = loop.retargeter.reset
    loop.retargeter.reset = lambda: warm_resets.append(True) or retarget_reset()
    stats = loop.run_stepped(steps)
    # the denoiser's past is reset with the warm starts, each time the watchdog asks for it
    assert stats["reengages"] >= 1 and len(resets) == len(warm_resets) >= stats["reengages"]


def test_live_online_mode_sends_the_frame_then_its_denoised_version_without_waiting():
    import dataclasses

    def slow(kp, t):  # a 40 ms denoiser that moves the hand 2 cm along x
        time.sleep(0.04)
        return kp + np.array([0.02, 0.0, 0.0])

    steps = demo_steps()[:60]  # stepped ticks past the ramp, then two by hand
    cfg = TeleopConfig(reengage_s=0.1, ramp_s=0.2, denoise="online")
    loop = TeleopLoop(None, NullServoHand(HAND), cfg, online_fn=slow, status=False)
    loop.open()  # live mode: the worker runs in its own thread
    try:
        for s in steps:
            loop.tick(s)
        time.sleep(0.1)  # the worker is idle again
        seen = []
        loop.observers.append(lambda t, c, kp: seen.append(None if kp is None else kp.copy()))
        frame = dataclasses.replace(steps[-1].frame, seq=999, timestamp=steps[-1].t)
        a = time.perf_counter()
        loop.tick(Step(steps[-1].t + 1e-3, frame, True, []))  # a new frame: sent at once, undenoised
        assert time.perf_counter() - a < 0.03 and seen[-1] is not None
        raw = seen[-1]
        loop.tick(Step(steps[-1].t + 2e-3, frame, True, []))  # the result is not there yet
        assert seen[-1] is None
        time.sleep(0.1)
        loop.tick(Step(steps[-1].t + 3e-3, frame, True, []))  # the same frame, now denoised
        # the denoised tracker keypoints, through the online chain's own IK: the hand moved 2 cm
        np.testing.assert_allclose(seen[-1] - raw, np.broadcast_to([0.02, 0.0, 0.0], (21, 3)), atol=1e-3)
        st = loop.stats(brief=True)["online"]
        assert not st["synchronous"] and st["added_latency_p50_ms"] >= 40
    finally:
        loop.close()


def test_glove_buttons_toggle_the_trigger_on_their_press_edge():
    import dataclasses

    calls = []

    def fn(poses, trans, fps):
        calls.append(len(poses))
        return np.zeros(HAND.num_joints), poses[-1], trans[-1]

    cfg = TeleopConfig(reengage_s=0.1, ramp_s=0.2, denoise="trigger", denoise_frames=4)
    loop = TeleopLoop(None, NullServoHand(HAND), cfg, denoise_fn=fn, status=False)
    loop.open()  # live mode: buttons are read from the frames (a replay uses the recorded events)
    try:
        held = {"trigger": range(6, 10), "a": range(14, 16)}  # frames held: 4, then 2 (30 fps)
        for s in demo_steps()[:80]:
            if s.frame is not None:
                k = s.frame.seq
                buttons = [b for b, r in held.items() if k in r]
                s = Step(s.t, dataclasses.replace(s.frame, data={"buttons": buttons}), True, [])
            loop.tick(s)
            time.sleep(0.002)  # the worker's turn
        c = loop.denoise.counts
        assert c["triggers"] == 1 and c["releases"] == 1  # one press each, however long held
        assert calls == [4]
    finally:
        loop.close()


def test_trigger_mode_end_to_end_with_the_shipped_denoiser():
    from gshoi.denoiser import Denoiser
    from gshoi.denoiser_config import DenoiseConfig
    from gshoi.gaussians.ply import read_ply
    from hardware.retarget import LeapRetargeter
    from hardware.servo.playback import leap_to_config
    from hardware.teleop.denoise import make_denoise_fn

    rt = LeapRetargeter()

    def to_target(kp):
        rt.reset()
        return leap_to_config(rt.retarget(kp)[None], HAND)[0]

    den = Denoiser("shipped:anchor", config=DenoiseConfig(gdp="off", fit_iterations=3))
    fn = make_denoise_fn(den, read_ply("gshoi/assets/demo/gaussians.ply"), to_target)
    cfg = TeleopConfig(reengage_s=0.1, ramp_s=0.2, denoise="trigger", trigger_ease_s=0.2)
    steps = demo_steps()
    steps[80].events = ("trigger",)
    steps[140].events = ("release",)
    cmds, stats, _ = run(steps, cfg, denoise_fn=fn)
    live, _, _ = run(demo_steps())
    assert stats["trigger"]["results"] == 1 and stats["trigger"]["failures"] == 0
    held = cmds[110:140]  # eased in (0.2 s = 24 ticks) and held: one command
    assert np.ptp(held, axis=0).max() < 1e-12 and not np.allclose(held[0], live[110])
    assert np.all((cmds >= HAND.lower - 1e-12) & (cmds <= HAND.upper + 1e-12))
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= HAND.max_step_rad + 1e-12)


def test_make_online_fn_works_in_the_object_frame():
    import torch

    from gshoi.geometry import axis_angle_to_matrix
    from hardware.teleop.denoise import make_online_fn

    M = np.eye(4)
    M[:3, :3] = axis_angle_to_matrix(torch.tensor([0.3, -0.2, 1.1], dtype=torch.float64)).numpy()
    M[:3, 3] = [0.1, -0.05, 0.3]
    got = []

    class Probe:
        def step(self, kp, t):
            got.append((kp.copy(), t))
            return kp + np.array([0.0, 0.0, 0.01])  # +1 cm along the object's z

    kp_obj = np.random.default_rng(0).normal(size=(21, 3)) * 0.02
    kp_trk = kp_obj @ M[:3, :3].T + M[:3, 3]
    out = make_online_fn(Probe(), M)(kp_trk, 5.0)
    np.testing.assert_allclose(got[0][0], kp_obj, atol=1e-12)
    assert got[0][1] == 5.0
    np.testing.assert_allclose(out, kp_trk + M[:3, :3] @ np.array([0.0, 0.0, 0.01]), atol=1e-12)
