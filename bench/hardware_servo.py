"""Servo benchmark: prints one JSON object.

    python bench/hardware_servo.py [--seconds S]

* ``sdk_cycles_per_s``: one GroupSyncWrite of 16 goal positions + one GroupSyncRead of 10 bytes
  (current, velocity, position) from 16 servos per cycle, unmodified dynamixel-sdk, against the bus
  emulator (LEAP hand: 16 x XC330 at 4 Mbaud, Return Delay Time 0) running in its own process;
  ``sdk_fast_cycles_per_s`` the same with FAST SYNC READ; ``*_inprocess`` with the emulator as a
  thread of this process (as in the tests: both share one GIL).
* ``driver_cycles_per_s``: ``DynamixelServoHand.send`` + ``read`` (safety filter, conversions,
  counters) through the same emulator; ``sim_cycles_per_s``: the software hand.
* ``wire_limit_cycles_per_s``: what the bytes of one cycle allow on a real 4 Mbaud bus (10 bits per
  byte, no return delay, no USB latency). A pty has no bit timing: the emulator numbers measure
  Python on both ends, not the bus. Real USB adapters add 1-16 ms of latency per read unless the
  FTDI latency timer is set to 1 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from gshoi.versions import with_versions

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

N_SERVOS = 16
BAUD = 4_000_000


def _sdk_cycles(port_path: str, seconds: float, fast: bool) -> float:
    import dynamixel_sdk as dxl

    port, ph = dxl.PortHandler(port_path), dxl.PacketHandler(2.0)
    assert port.openPort() and port.setBaudRate(BAUD)
    ids = list(range(N_SERVOS))
    for i in ids:  # like the LEAP hand: current-based position mode, torque on, no return delay
        ph.write1ByteTxRx(port, i, 64, 0)
        ph.write1ByteTxRx(port, i, 9, 0)
        ph.write1ByteTxRx(port, i, 11, 5)
        ph.write1ByteTxRx(port, i, 64, 1)
    sw, sr = dxl.GroupSyncWrite(port, ph, 116, 4), dxl.GroupSyncRead(port, ph, 126, 10)
    for i in ids:
        sr.addParam(i)
    n, fails, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        sw.clearParam()
        goal = 2048 + int(200 * np.sin(n / 50))
        for i in ids:
            sw.addParam(i, list(goal.to_bytes(4, "little")))
        sw.txPacket()
        fails += (sr.fastSyncRead() if fast else sr.txRxPacket()) != dxl.COMM_SUCCESS
        n += 1
    dt = time.perf_counter() - t0
    for i in ids:
        ph.write1ByteTxRx(port, i, 64, 0)
    port.closePort()
    if fails:
        raise RuntimeError(f"{fails} failed sync reads against a fault-free emulator")
    return n / dt


def _driver_cycles(port_path: str, seconds: float) -> float:
    from hardware.servo import load_servo_config
    from hardware.servo.dynamixel import DynamixelServoHand

    cfg = load_servo_config(REPO / "configs" / "leap_hand.yaml")
    n = 0
    with DynamixelServoHand(cfg, port=port_path) as hand:
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            hand.send(np.full(N_SERVOS, 0.3 * np.sin(n / 50)))
            hand.read()
            n += 1
        dt = time.perf_counter() - t0
        assert hand.stats()["comm_errors"] == 0
    return n / dt


def _sim_cycles(seconds: float) -> float:
    from hardware.servo import load_servo_config
    from hardware.servo.sim import SimServoHand

    n = 0
    with SimServoHand(load_servo_config(REPO / "configs" / "leap_hand.yaml")) as hand:
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            hand.send(np.full(N_SERVOS, 0.3 * np.sin(n / 50)))
            hand.read()
            n += 1
        return n / (time.perf_counter() - t0)


def _wire_limit() -> dict:
    sync_write = 14 + N_SERVOS * (1 + 4)  # header+id+len+inst+addr+len+crc, then id+4 bytes each
    sync_read = 14 + N_SERVOS
    status = N_SERVOS * (11 + 10)
    fast_status = 8 + N_SERVOS * (10 + 4)
    per_byte = 10 / BAUD
    return {
        "bytes_per_cycle": sync_write + sync_read + status,
        "wire_limit_cycles_per_s": round(1 / ((sync_write + sync_read + status) * per_byte), 1),
        "wire_limit_fast_cycles_per_s": round(1 / ((sync_write + sync_read + fast_status) * per_byte), 1),
    }


def run(seconds: float = 2.0) -> dict:
    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator

    out: dict = {"servos": N_SERVOS, "baudrate": BAUD, "seconds_per_measurement": seconds}
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # The emulator in its own process, as `gshoi emulate dynamixel` runs it (first line: the port).
    code = (
        "import sys; from hardware.emulators.runner import run_dynamixel; "
        "run_dynamixel(sys.argv[1], return_delay_time=0, seconds=float(sys.argv[2]))"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, f"0-{N_SERVOS - 1}", str(6 * seconds + 30)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )
    try:
        port = proc.stdout.readline().strip()
        out["sdk_cycles_per_s"] = round(_sdk_cycles(port, seconds, fast=False), 1)
        out["sdk_fast_cycles_per_s"] = round(_sdk_cycles(port, seconds, fast=True), 1)
        out["driver_cycles_per_s"] = round(_driver_cycles(port, seconds), 1)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    with DynamixelBusEmulator(range(N_SERVOS), return_delay_time=0, record=False) as emu:
        out["sdk_cycles_per_s_inprocess"] = round(_sdk_cycles(emu.port, seconds, fast=False), 1)
        out["driver_cycles_per_s_inprocess"] = round(_driver_cycles(emu.port, seconds), 1)
    out["sim_cycles_per_s"] = round(_sim_cycles(seconds / 2), 1)
    out.update(_wire_limit())
    out["machine"] = {"python": platform.python_version(), "cpus": os.cpu_count(), "load": os.getloadavg()[0]}
    out["note"] = "pty emulator: measures Python on both ends, not a real 4 Mbaud bus (see wire_limit_*)"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="duration of each measurement")
    print(json.dumps(with_versions(run(ap.parse_args().seconds))))


if __name__ == "__main__":
    main()
