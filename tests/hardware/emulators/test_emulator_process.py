"""Emulators in a child process (hardware.emulators.process): reachable, counted, and safe-checked."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from hardware.emulators.process import EmulatorProcess
from hardware.errors import DeviceError
from hardware.servo import xseries as X
from hardware.servo.config import load_servo_config
from hardware.servo.dynamixel import DynamixelServoHand, SdkBus

CONFIG = "configs/leap_hand.yaml"
HAND = load_servo_config(CONFIG)


def _bus_options() -> dict:
    return {
        "ids": list(HAND.ids),
        "model": HAND.model,
        "baudrate": HAND.baudrate,
        "return_delay_time": 0,
        "record": False,
        "monitor_config": CONFIG,
    }


@pytest.mark.usefixtures("dxl")
def test_bus_in_a_child_process_serves_the_driver_and_reports_what_it_received():
    with EmulatorProcess("dynamixel", **_bus_options()) as bus:
        assert bus._proc.pid != os.getpid() and os.path.exists(bus.address)
        hand = DynamixelServoHand(HAND, port=bus.address)
        hand.connect()
        start = hand.read().position
        sent = 0
        for k in range(40):  # a slow sine, inside the limits and the step cap
            hand.send(np.clip(start + 0.05 * np.sin(k / 5), HAND.lower, HAND.upper))
            sent += 1
        assert hand.read().alive.all()
        hand.disconnect()
    r = bus.result
    assert r is not None and r["stats"]["packets"] > sent
    wire = r["wire_safety"]
    # the connect's goal write, one sync write per send (16 servos each)
    assert wire["goal_writes"] == 16 * (sent + 1)
    assert wire["unsafe_commands"] == 0 and wire["step_cap_violations"] == 0
    assert wire["torque_writes"] >= 16 * 2  # torque on at connect, off at disconnect


@pytest.mark.usefixtures("dxl")
def test_the_child_s_wire_monitor_catches_an_out_of_limit_goal():
    """Bypass the driver's safety filter (a raw sync write) so the monitor has something to flag."""
    with EmulatorProcess("dynamixel", **_bus_options()) as bus:
        raw = SdkBus(bus.address, HAND.baudrate)
        raw.open()
        try:
            j = HAND.joints[0]
            beyond = (np.pi + j.zero_offset + j.direction * (j.upper + 0.5)) * X.TICKS_PER_RAD
            assert raw.sync_write(X.ADDR["goal_position"], 4, {j.id: round(beyond)}) == 0
            time.sleep(0.2)  # the child handles the packet on its own schedule
        finally:
            raw.close()
    wire = bus.result["wire_safety"]
    assert wire["goal_writes"] == 1 and wire["unsafe_commands"] == 1
    assert wire["violations"][0]["id"] == HAND.joints[0].id


@pytest.mark.usefixtures("websockets")
def test_leap_server_in_a_child_process_streams_frames():
    from hardware.trackers.factory import open_tracker

    with EmulatorProcess("leap", fps=100, seed=3, synthetic_seconds=5) as leap:
        assert leap.address.startswith("ws://127.0.0.1:")
        tracker = open_tracker(f"leap-ws:{leap.address}")
        tracker.connect()
        try:
            deadline = time.monotonic() + 10
            while tracker.status("right").frame is None and time.monotonic() < deadline:
                time.sleep(0.02)
            time.sleep(0.5)
            frame = tracker.status("right").frame
        finally:
            tracker.close()
    assert frame is not None and np.isfinite(frame.keypoints).all() and frame.seq > 10
    assert leap.result["stats"]["frames_sent"] >= frame.seq
    assert "client_messages" not in leap.result["stats"]


def test_bad_kind_and_a_child_that_fails_to_start_are_errors():
    with pytest.raises(ValueError, match="unknown emulator kind"):
        EmulatorProcess("glove")
    with pytest.raises(DeviceError, match="baud rate 123"):
        EmulatorProcess("dynamixel", ids=[1], baudrate=123).start()
