"""Fault injection with counted outcomes: the quick, seeded subset of bench/reliability_devices.py.

Through the emulators and the real protocols (hardware/emulators/faults/): malformed tracker
messages land in the counter their kind names and never crash a reader; disconnected trackers
report the loss, hold the last frame and are back within 1 s; random servo targets under faults
never put an out-of-limit or over-cap goal on the wire; SIGINT, SIGTERM and exceptions leave every
servo with torque off; ESP32 gloves are detected.
"""

from __future__ import annotations

import numpy as np
import pytest

from hardware.emulators import faults as F


def _assert_counted(report: dict) -> None:
    assert report["mismatch"] == {}, report["mismatch"]
    assert report["crashes"] == 0 and report["reader_alive"]
    assert report["messages_counted"] == report["messages_sent"]
    garbage = {k for k, (counter, _) in report["kinds_table"].items() if counter != "frames"}
    assert garbage <= set(report["by_kind"]), "every garbage kind was sent"


@pytest.mark.usefixtures("websockets")
def test_malformed_leap_messages_are_all_counted():
    r = F.fuzz_leap(1000, seed=1)
    _assert_counted({**r, "kinds_table": F.LEAP_KINDS})
    assert r["malformed_sent"] >= 750


@pytest.mark.usefixtures("pyserial")
def test_malformed_glove_lines_are_all_counted():
    r = F.fuzz_glove(1000, seed=2)
    _assert_counted({**r, "kinds_table": F.GLOVE_KINDS})
    assert r["range_detected"] is None  # the AVR glove was never taken for an ESP32


def test_malformed_hid_reports_are_all_counted():
    r = F.fuzz_hid(1000, seed=3)
    _assert_counted({**r, "kinds_table": F.HID_KINDS})


@pytest.mark.parametrize(("tracker", "needs"), [("leap", "websockets"), ("glove", "serial"), ("hid", None)])
def test_disconnects_hold_the_last_frame_and_reconnect_within_a_second(tracker, needs):
    if needs:
        pytest.importorskip(needs)
    reconnect = {"leap": F.reconnect_leap, "glove": F.reconnect_glove, "hid": F.reconnect_hid}[tracker]
    r = reconnect(2, seed=4, down_s=(0.2, 0.6))
    assert r["reconnected"] == r["disconnects"] == 2
    assert r["max_reconnect_s"] <= 1.0, r["events"]
    assert r["held_last_frame"] and r["reported_lost"] == 2
    assert r["tracker_reconnects"] == 2


@pytest.mark.usefixtures("pyserial")
def test_esp32_gloves_are_detected_and_noise_is_not():
    r = F.esp32_detection(seconds=0.6, seed=5)
    assert r["ok"], r
    assert r["esp32_glove"]["out_of_range"] < 8  # only the lines before the switch
    assert r["noisy_avr_glove"]["out_of_range"] == r["noisy_avr_glove"]["noisy_lines_sent"] > 0


@pytest.mark.usefixtures("pyserial")
def test_probe_of_an_esp32_glove_keeps_frames_or_says_what_to_pass():
    from hardware.emulators.glove import GloveEmulator, sine_script
    from hardware.trackers.probe import probe

    with GloveEmulator(sine_script(1.0), esp32=True, rate=200.0) as emu:
        report, track = probe(f"lucidgloves:{emu.port}@115200", 0.5)
        assert track is not None and report["frames_saved"] > 50
        assert report["stats"]["range_detected"] == "esp32"
        report, track = probe(f"lucidgloves:{emu.port}@115200?esp32=false", 0.3)
    assert track is None and "?esp32=true" in report["hint"]


@pytest.mark.usefixtures("dxl")
def test_random_targets_under_faults_never_leave_the_limits_on_the_wire():
    r = F.fuzz_servo(
        500,
        seed=6,
        faults="drop=0.003,crc=0.01,garbage=0.01,late=0.002,latency_ms=0.05,jitter_ms=0.2",
        kill_rate=0.006,
    )
    assert r["unsafe_commands"] == 0 and r["step_cap_violations"] == 0, r["violations"]
    assert r["goal_writes_on_wire"] >= 500 * 14
    assert r["faults_injected"] > 50 and r["comm_errors"] > 0 and r["retries"] > 0
    assert r["kills"] >= 1 and r["kills_flagged_dead"] == r["kills"] and not r["kills_never_flagged"]
    assert r["returns_flagged_revived"] == r["returns"]
    assert r["clipped"] > 0 and r["step_capped"] > 0 and r["nonfinite_rejected"] > 0
    assert r["torque_left_on_after_exit"] == []


@pytest.mark.usefixtures("dxl")
def test_signals_and_exceptions_at_random_points_leave_torque_off():
    r = F.signal_runs(len(F.CHILD_MODES), seed=7)
    assert r["by_mode"] == dict.fromkeys(F.CHILD_MODES, 1)  # one run of each
    assert r["torque_left_on"] == 0, r["failed_runs"]
    assert r["hung"] == 0


def test_wire_monitor_flags_what_it_should():
    """The checker itself: an out-of-limit goal, an over-cap step and a torque-on jump are caught."""
    from hardware.emulators.dynamixel_bus import WireWrite
    from hardware.servo import xseries as X

    config = F.fuzz_config()

    class Emu:
        def get(self, i, name):
            return X.CENTER_TICKS

        def observe_writes(self, fn):
            self.fn = fn

    emu = Emu()
    m = F.WireSafetyMonitor(config, emu)
    cap = config.max_step_rad * X.TICKS_PER_RAD

    def goal(v, torque=1, pos=2048.0, dxl_id=1):
        emu.fn(WireWrite(0.0, dxl_id, 116, int(v).to_bytes(4, "little", signed=True), 0, torque, pos))

    goal(2048 + int(cap))  # a full step: fine
    goal(2048 + 3 * int(cap))  # two steps at once
    goal(4095)  # way past index_mcp's upper limit (2.23 rad)
    goal(2048, torque=0, pos=3000.0)  # torque off, goal set far from the shaft…
    emu.fn(WireWrite(0.0, 1, 64, b"\x01", 0, 0, 3000.0))  # …then torque on: a jump
    rep = m.report()
    assert rep["step_cap_violations"] == 3 and rep["unsafe_commands"] == 1
    assert np.isclose(m.limits[1][1], (np.pi + 2.23) * X.TICKS_PER_RAD)
