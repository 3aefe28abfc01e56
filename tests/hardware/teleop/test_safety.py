"""The safety supervisor's rules, one by one, with the timing given explicitly."""

from __future__ import annotations

import numpy as np
import pytest

from gshoi.errors import FileFormatError, GshoiError
from hardware.teleop.config import TeleopConfig
from hardware.teleop.safety import Supervisor

J = 4
LO, HI = np.full(J, -1.0), np.full(J, 1.0)
STEP = 0.05
DT = 1.0 / 100.0


def make(**kw) -> Supervisor:
    cfg = TeleopConfig(
        rate_hz=100.0, reengage_s=0.1, ramp_s=0.2, hold_after_s=0.1, rest_after_s=0.5, rest_ease_s=0.2, **kw
    )
    return Supervisor(cfg, LO, HI, STEP, start=np.full(J, 0.2), rest=np.array([0.5, -0.5, 0.0, 0.0]))


def run(sup, t0, n, event, target=None, **kw):
    out = []
    for k in range(n):
        t = t0 + k * DT
        out.append(sup.step(t, event, target, frame_time=t if event == "valid" else None, **kw))
    return out, t0 + n * DT


def test_waits_at_the_present_position_then_ramps_in_smoothly():
    sup = make()
    target = np.full(J, 0.4)
    decs, t = run(sup, 0.0, 10, "valid", target)  # 0.1 s of tracking: still waiting
    assert all(np.allclose(d.command, 0.2) for d in decs[:9]) and decs[0].state == "wait"
    decs, t = run(sup, t, 30, "valid", target)
    cmds = np.array([d.command[0] for d in decs])
    assert decs[0].state == "ramp" and decs[-1].state == "track"
    assert np.all(np.diff(cmds) >= -1e-12) and np.isclose(cmds[-1], 0.4)
    assert np.abs(np.diff(cmds)).max() < 0.2 / 20 * 1.5 + 1e-9  # smoothstep over 0.2 s, not a jump


def engaged() -> tuple[Supervisor, float]:
    sup = make()
    _, t = run(sup, 0.0, 40, "valid", np.full(J, 0.2))
    assert sup.state == "track"
    return sup, t


def test_a_refused_frame_or_a_lost_tracker_holds_on_the_same_tick():
    sup, t = engaged()
    last = sup.step(t, "valid", np.full(J, 0.25), frame_time=t).command
    d = sup.step(t + DT, "refused")
    assert d.state == "hold" and np.array_equal(d.command, last)
    d = sup.step(t + 2 * DT, "valid", np.full(J, 0.3), frame_time=t + 2 * DT)  # a glitch: resume
    assert d.state == "track" and np.allclose(d.command, 0.25 + STEP)
    d = sup.step(t + 3 * DT, "valid", np.full(J, 0.3), frame_time=t + 3 * DT, lost=True)
    assert d.state == "hold" and sup.counts["tracking_lost"] == 1 and sup.counts["holds"] == 2


def test_watchdog_holds_at_100ms_rests_at_1s_and_reengages_only_after_valid_tracking():
    sup, t = engaged()
    held = sup.command.copy()
    decs, t = run(sup, t, 9, "none")  # < 100 ms without a frame: the last command stays
    assert all(d.state == "track" for d in decs)
    decs, t = run(sup, t, 2, "none")
    assert decs[-1].state == "hold" and sup.counts["tracking_lost"] == 1
    decs, t = run(sup, t, 60, "none")
    states = [d.state for d in decs]
    assert "rest" in states and sup.counts["rests"] == 1
    assert np.allclose(decs[-1].command, [0.5, -0.5, 0.0, 0.0])  # eased to the rest pose
    assert all(
        np.abs(d.command - held).max() <= np.abs(np.array([0.5, -0.5, 0, 0]) - held).max() + 1e-9
        for d in decs
    )
    # a valid frame does not re-engage at once: filters reset, then reengage_s of valid tracking
    d = sup.step(t, "valid", np.full(J, 0.8), frame_time=t)
    assert d.state == "reengage" and d.reset_filters and not d.following
    decs, t = run(sup, t + DT, 5, "valid", np.full(J, 0.8))
    assert all(not d.following for d in decs)
    d = sup.step(t, "refused")  # the period breaks: start over
    decs, t = run(sup, t + DT, 9, "valid", np.full(J, 0.8))
    assert all(not d.following for d in decs)
    decs, t = run(sup, t, 40, "valid", np.full(J, 0.8))
    assert decs[-1].state == "track" and np.allclose(decs[-1].command, 0.8)


def test_no_command_leaves_the_limits_or_exceeds_the_step_cap():
    rng = np.random.default_rng(1)
    sup = make()
    prev = sup.command.copy()
    prev_in = np.clip(prev, LO, HI)
    t = 0.0
    for _ in range(3000):
        t += DT
        r = rng.random()
        target = rng.uniform(-3, 3, J)
        target[rng.random(J) < 0.1] = rng.choice([np.nan, np.inf, -np.inf, 1e9])
        ev = "valid" if r < 0.7 else ("refused" if r < 0.85 else "none")
        d = sup.step(t, ev, target if ev == "valid" else None, frame_time=t, lost=rng.random() < 0.02)
        assert np.isfinite(d.command).all()
        assert np.all(d.command >= LO - 1e-12) and np.all(d.command <= HI + 1e-12)
        assert np.abs(d.command - prev).max() <= STEP + 1e-12
        prev = d.command
    assert prev_in is not None


def test_config_validation_and_yaml_errors_name_the_file_and_key(tmp_path):
    with pytest.raises(GshoiError, match="rate_hz"):
        TeleopConfig(rate_hz=0)
    with pytest.raises(GshoiError, match="rest_after_s"):
        TeleopConfig(hold_after_s=2.0, rest_after_s=1.0)
    with pytest.raises(GshoiError, match="filter"):
        TeleopConfig(filter="kalman")
    p = tmp_path / "t.yaml"
    p.write_text("teleop:\n  rate_hz: 200\n  filter: oneeuro\n")
    cfg = TeleopConfig.from_yaml(p)
    assert cfg.rate_hz == 200.0 and cfg.filter == "oneeuro"
    p.write_text("teleop:\n  min_confidence: 3\n")
    with pytest.raises(FileFormatError, match=r"t\.yaml.*min_confidence"):
        TeleopConfig.from_yaml(p)
    p.write_text("teleop:\n  rate: 3\n")
    with pytest.raises(FileFormatError, match=r"t\.yaml.*rate"):
        TeleopConfig.from_yaml(p)
