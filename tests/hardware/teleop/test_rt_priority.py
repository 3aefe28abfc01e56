"""The control thread's real-time scheduling option (teleop config ``rt_priority``)."""

from __future__ import annotations

import logging
import os
import threading

import pytest

from gshoi.errors import GshoiError
from hardware.servo.config import load_servo_config
from hardware.servo.null import NullServoHand
from hardware.teleop import timing
from hardware.teleop.config import TeleopConfig
from hardware.teleop.loop import TeleopLoop
from hardware.trackers.factory import open_tracker

HAND = load_servo_config("configs/leap_hand.yaml")


def test_rt_priority_is_validated():
    assert TeleopConfig().rt_priority == 0  # off unless asked for
    assert TeleopConfig(rt_priority=50).rt_priority == 50
    for bad in (-1, 100, 1.5, True, "50"):
        with pytest.raises(GshoiError, match="rt_priority"):
            TeleopConfig(rt_priority=bad)


def test_set_rt_priority_asks_for_sched_fifo_on_the_calling_thread(monkeypatch):
    calls = []
    monkeypatch.setattr(
        os, "sched_setscheduler", lambda pid, policy, param: calls.append((pid, policy, param))
    )
    assert timing.set_rt_priority(0) == 0 and calls == []
    assert timing.set_rt_priority(42) == 42
    ((pid, policy, param),) = calls
    assert pid == 0 and policy == os.SCHED_FIFO and param.sched_priority == 42


def test_refused_rt_priority_warns_and_falls_back(monkeypatch, caplog):
    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.WARNING, logger="hardware.teleop.timing"):
        assert timing.set_rt_priority(10) == 0
    assert "real-time priority 10" in caplog.text


@pytest.mark.parametrize("allowed", [True, False])
def test_live_loop_applies_it_on_its_control_thread(monkeypatch, allowed):
    threads = []

    def fake(pid, policy, param):
        threads.append(threading.current_thread().name)
        if not allowed:
            raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", fake)
    cfg = TeleopConfig(rt_priority=7, reengage_s=0.05, ramp_s=0.1)
    loop = TeleopLoop(open_tracker("synthetic:0"), NullServoHand(HAND), cfg, status=False)
    with loop:
        loop.wait(0.3)
    stats = loop.stats()
    assert threads == ["teleop-control"]  # the control thread only, once
    assert stats["rt_priority"] == (7 if allowed else 0)
    assert stats["ticks"] > 10 and not stats["torque_enabled_at_end"]
