"""End to end through the emulators: Leap → teleop → DYNAMIXEL bus on a pty, glove → teleop → sim,
faults mid-run, the wire safety property, torque off after signals, kill -9 recordings, CLI replay."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import wait_until

from hardware.emulators.faults import LEAP_HAND_CONFIG, REPO_ROOT, WireSafetyMonitor, child_env
from hardware.servo.config import load_servo_config
from hardware.teleop.config import TeleopConfig
from hardware.teleop.loop import TeleopLoop
from hardware.teleop.record import read_recording

pytestmark = pytest.mark.usefixtures("one_torch_thread")
HAND = load_servo_config(LEAP_HAND_CONFIG)
CFG = dict(reengage_s=0.1, ramp_s=0.3)


def bus():
    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator

    return DynamixelBusEmulator(
        HAND.ids, model=HAND.model, baudrate=HAND.baudrate, return_delay_time=0, record=False
    )


def torque(emu) -> list[int]:
    return [emu.get(i, "torque_enable") for i in HAND.ids]


def test_leap_to_dynamixel_with_faults_is_safe_and_replays_exactly(dxl, websockets, tmp_path):
    from hardware.emulators.leap_ws_server import LeapWsEmulator
    from hardware.servo.dynamixel import DynamixelServoHand
    from hardware.trackers.factory import open_tracker

    rec_path = tmp_path / "run.gstl"
    with bus() as emu, LeapWsEmulator(fps=110, seed=2, synthetic_seconds=6.0) as leap:
        monitor = WireSafetyMonitor(HAND, emu)
        tracker = open_tracker(f"leap-ws:{leap.url}")
        servo = DynamixelServoHand(HAND, port=emu.port)
        loop = TeleopLoop(tracker, servo, TeleopConfig(**CFG), record=rec_path, status=False)
        with loop:
            # connected and ramped in (a loaded machine may take longer than the 1.2 s it usually does)
            assert wait_until(lambda: all(torque(emu)), 10.0)
            time.sleep(0.5)
            leap.inject_garbage(30)  # garbage mid-run: counted by the tracker, the loop keeps going
            time.sleep(0.4)
            leap.pause()  # tracking lost for 0.4 s: the watchdog holds, then re-engages
            time.sleep(0.4)
            leap.resume()
            # tracking again for a while (ticks, not seconds: a loaded machine ticks slower)
            assert wait_until(
                lambda: loop.supervisor.state == "track" and loop.state_ticks.get("track", 0) > 60, 20.0
            )
        stats = loop.stats()
        wire = monitor.report()
        assert torque(emu) == [0] * len(HAND.ids)  # torque off at the end
    assert wire["goal_writes"] > 50 and wire["unsafe_commands"] == 0 and wire["step_cap_violations"] == 0
    assert stats["tracker"]["malformed"] + stats["tracker"]["errors"] >= 1
    assert stats["tracking_lost"] >= 1 and stats["holds"] >= 1 and stats["reengages"] >= 1
    assert stats["ticks_by_state"]["track"] > 50 and stats["final_state"] == "track"
    # Rates are measured by bench/teleop.py, not here: this only checks the loop ran and timed itself.
    assert stats["loop_hz"] > 5 and stats["latency_p50_ms"] is not None
    rec = read_recording(rec_path)
    assert rec.clean and rec.num_ticks == stats["ticks"]
    # CLI replay of the recording, no device: the same commands, tick for tick
    from gshoi.cli.main import main

    out = tmp_path / "replay.gstl"
    rc = main(
        ["teleop", "--tracker", f"replay:{rec_path}", "--servo", "none", "--fast", "--quiet"]
        + ["--record", str(out), "--stats", str(tmp_path / "replay.json")]
    )
    assert rc == 0
    again = read_recording(out)
    assert np.array_equal(again.ticks["command"], rec.ticks["command"])
    assert json.loads((tmp_path / "replay.json").read_text())["mode"] == "stepped"


def test_glove_to_sim_follows_the_fingers(pyserial):
    from hardware.emulators.glove import GloveEmulator, sine_script
    from hardware.servo.sim import SimServoHand
    from hardware.trackers.factory import open_tracker

    with GloveEmulator(sine_script(1.0), rate=100) as glove:
        loop = TeleopLoop(open_tracker(glove.spec), SimServoHand(HAND), TeleopConfig(**CFG), status=False)
        cmds = []
        with loop:
            end = time.monotonic() + 20.0  # normally 2.5 s; a loaded machine delivers frames slower
            while time.monotonic() < end:
                time.sleep(0.02)
                cmds.append(loop.last_command.copy())
                if (
                    len(cmds) >= 125
                    and loop.stats()["frames"] > 150
                    and loop.state_ticks.get("track", 0) > 50
                ):
                    break
        stats = loop.stats()
    cmds = np.array(cmds)
    assert stats["frames"] > 150 and stats["ticks_by_state"]["track"] > 50
    assert np.ptp(cmds[-60:], axis=0).max() > 0.2  # the fingers open and close
    assert not stats["torque_enabled_at_end"]


def teleop_cmd(*extra: str) -> list[str]:
    return [sys.executable, "-m", "gshoi.cli", "teleop", "--tracker", "synthetic:0", "--quiet", *extra]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_cleanly_with_torque_off(dxl, tmp_path, sig):
    with bus() as emu:
        stats = tmp_path / "s.json"
        p = subprocess.Popen(
            teleop_cmd("--servo", f"dynamixel:{emu.port}", "--stats", str(stats)),
            env=child_env(),
            cwd=str(REPO_ROOT),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        try:
            end = time.monotonic() + 60
            while not all(torque(emu)) and time.monotonic() < end and p.poll() is None:
                time.sleep(0.05)
            assert all(torque(emu)), p.stderr.read().decode()[-2000:] if p.poll() is not None else "no torque"
            time.sleep(0.8)
            p.send_signal(sig)
            _, err = p.communicate(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
        assert p.returncode == 3, err.decode()[-2000:]
        assert torque(emu) == [0] * len(HAND.ids)
        assert json.loads(stats.read_text())["stop_reason"] == f"{signal.Signals(sig).name} received"


def test_kill_9_leaves_a_readable_recording_missing_at_most_a_tenth_of_a_second(tmp_path):
    path = tmp_path / "k.gstl"
    p = subprocess.Popen(
        teleop_cmd("--servo", "none", "--record", str(path)),
        env=child_env(),
        cwd=str(REPO_ROOT),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and not (path.exists() and path.stat().st_size > 200_000):
            time.sleep(0.05)
        t_kill = time.monotonic()  # CLOCK_MONOTONIC: the same clock as the child's timestamps
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    rec = read_recording(path)
    assert not rec.clean and rec.num_ticks > 50
    assert t_kill - rec.ticks["t"][-1] <= 0.1 + 2 / 120.0, (t_kill, rec.ticks["t"][-1], rec.summary())
