"""SIGINT, SIGTERM and exceptions at random points of a servo child process: torque off after each."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from hardware.emulators.faults.common import LEAP_HAND_CONFIG, REPO_ROOT
from hardware.emulators.faults.servo import random_target

# =============================================================================================
# SIGINT / SIGTERM / exceptions → torque off
# =============================================================================================
CHILD_MODES = (
    "SIGINT",
    "SIGTERM",
    "exception_in_loop",
    "exception_in_bus",
    "exception_in_shutdown_broadcast",
    "exception_in_shutdown_confirm",
)


_MODE_P = (0.25, 0.25, 0.125, 0.125, 0.125, 0.125)


def servo_child_main(argv: Sequence[str] | None = None) -> int:
    """The child of :func:`signal_runs`: connect to PORT with CONFIG, print ``ready``, stream random
    targets at ~200 Hz until interrupted (or ``--seconds``). ``--raise-at N`` raises at loop
    iteration N; ``--bus-raise-at N`` makes the N-th bus call raise once (connect included)."""
    import argparse

    from hardware.servo import load_servo_config
    from hardware.servo.dynamixel import DynamixelServoHand, SdkBus

    ap = argparse.ArgumentParser(prog="servo-child")
    ap.add_argument("port")
    ap.add_argument("config")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--raise-at", type=int, default=-1)
    ap.add_argument("--bus-raise-at", type=int, default=-1)
    ap.add_argument("--shutdown-fault", choices=("broadcast", "confirm"), default=None)
    a = ap.parse_args(argv)
    config = load_servo_config(a.config)
    bus = SdkBus(a.port, config.baudrate)
    if a.bus_raise_at >= 0 or a.shutdown_fault:
        bus = RaisingBus(bus, a.bus_raise_at, a.shutdown_fault)
    rng = np.random.default_rng(a.seed)
    with DynamixelServoHand(config, port=a.port, bus=bus) as hand:
        print("ready", flush=True)
        end = time.monotonic() + a.seconds
        k = 0
        while time.monotonic() < end:
            hand.send(random_target(rng, config.lower, config.upper, hand.command))
            hand.read()
            if k == a.raise_at:
                raise RuntimeError(f"injected failure at iteration {k}")
            k += 1
            time.sleep(0.005)
    return 0


class RaisingBus:
    """Wraps a bus; raises RuntimeError once: at its ``at``-th transaction call, or during the
    shutdown — in the torque-off broadcast (``shutdown="broadcast"``) or in the first per-servo
    write after it (``"confirm"``)."""

    _CALLS = ("ping", "write", "read", "broadcast_write", "sync_write", "sync_read")

    def __init__(self, bus, at: int = -1, shutdown: str | None = None) -> None:
        self._bus, self._at, self._n = bus, at, 0
        self._shutdown, self._broadcasts, self._raised = shutdown, 0, False

    def __getattr__(self, name: str):
        attr = getattr(self._bus, name)
        if name not in self._CALLS:
            return attr

        def call(*args, **kwargs):
            self._n += 1
            if name == "broadcast_write":
                self._broadcasts += 1
            hit = self._n == self._at
            if self._shutdown == "broadcast" and name == "broadcast_write":
                hit = True
            if self._shutdown == "confirm" and name == "write" and self._broadcasts:
                hit = True
            if hit and not self._raised:
                self._raised = True
                raise RuntimeError(f"injected failure in bus.{name} (call {self._n})")
            return attr(*args, **kwargs)

        return call


def child_command(port: str, config: str | Path, seed: int, mode: str, rng: np.random.Generator) -> list[str]:
    """argv of :func:`servo_child_main` for one run of ``mode``."""
    argv = [
        sys.executable,
        "-c",
        "import sys; from hardware.emulators.faults import servo_child_main; sys.exit(servo_child_main())",
        port,
        str(config),
        "--seed",
        str(seed),
    ]
    if mode == "exception_in_loop":
        argv += ["--raise-at", str(int(rng.integers(0, 150)))]
    elif mode == "exception_in_bus":
        argv += ["--bus-raise-at", str(int(rng.integers(1, 400)))]  # ~150 calls to connect 16 servos
    elif mode.startswith("exception_in_shutdown"):  # an exception ends the loop, another the shutdown
        argv += ["--raise-at", str(int(rng.integers(0, 100)))]
        argv += ["--shutdown-fault", mode.rsplit("_", 1)[1]]
    return argv


def child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH", "")]))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def signal_runs(
    n: int = 5,
    seed: int = 0,
    *,
    faults: str = "drop=0.02,crc=0.02,garbage=0.01",
    config_path: str | Path = LEAP_HAND_CONFIG,
    extra_commands: Sequence[tuple[str, Callable[[str], list[str]]]] = (),
    extra_share: float = 0.0,
    early_share: float = 0.2,
    timeout: float = 30.0,
) -> dict:
    """``n`` child processes drive the hand on one bus emulator and are stopped by SIGINT, SIGTERM
    or an exception (at a random loop iteration, or in a random bus call, connect included);
    signals come ``early_share`` of the time at a random moment of start-up (import, connect),
    else at a random moment of streaming. ``extra_commands``: (name, port → argv) children such as
    ``gshoi servo play``, used for ``extra_share`` of the signal runs. After each exit every
    servo's Torque Enable must be 0."""
    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator, FaultConfig
    from hardware.servo import load_servo_config

    config = load_servo_config(config_path)
    rng = np.random.default_rng(seed)
    runs = []
    env = child_env()
    emu = DynamixelBusEmulator(
        config.ids,
        model=config.model or "XC330-M288",
        baudrate=config.baudrate,
        faults=FaultConfig.parse(faults, seed),
        return_delay_time=0,
        record=False,
    )
    with emu:
        for r in range(n):
            # each mode once, then half signals (SIGINT, SIGTERM), half the four kinds of exception
            mode = CHILD_MODES[r] if r < len(CHILD_MODES) else str(rng.choice(CHILD_MODES, p=_MODE_P))
            command = "servo_child"
            argv = child_command(emu.port, config_path, seed * 1000 + r, mode, rng)
            if mode.startswith("SIG") and extra_commands and rng.random() < extra_share:
                command, make = extra_commands[int(rng.integers(len(extra_commands)))]
                argv = make(emu.port)
            runs.append(_one_run(emu, config, argv, command, mode, rng, env, early_share, timeout))
            _reset_bus(emu, config)
    left_on = [r for r in runs if r["torque_on"]]
    return {
        "signal_runs": n,
        "by_mode": dict(Counter(r["mode"] for r in runs)),
        "by_command": dict(Counter(r["command"] for r in runs)),
        "by_phase": dict(Counter(r["phase"] for r in runs)),
        "torque_left_on": len(left_on),
        "hung": sum(r["hung"] for r in runs),
        "exit_codes": dict(Counter(str(r["returncode"]) for r in runs)),
        "failed_runs": left_on[:10],
        "mean_run_s": round(float(np.mean([r["seconds"] for r in runs])), 3) if runs else 0.0,
    }


def _all_torque(emu, config) -> bool:
    return all(emu.get(i, "torque_enable") == 1 for i in config.ids)


def _reset_bus(emu, config) -> None:
    """Between runs: no servo is left dead or mid-packet (the next child starts clean)."""
    for i in config.ids:
        emu.revive(i)


def _one_run(emu, config, argv, command, mode, rng, env, early_share, timeout) -> dict:
    t0 = time.monotonic()
    p = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=str(REPO_ROOT), text=True
    )
    phase = "streaming"
    try:
        if mode.startswith("SIG"):
            sig = signal.SIGINT if mode == "SIGINT" else signal.SIGTERM
            if rng.random() < early_share:
                phase = "startup"
                time.sleep(float(rng.uniform(0.0, 0.8)))  # import, port open, ping, configure…
            else:
                # streaming: the child said ready (or, for other commands, torque is on everywhere)
                ready = _wait_ready(p, emu, config, command, timeout=15.0)
                phase = "streaming" if ready else "startup"
                time.sleep(float(rng.uniform(0.0, 0.4)))
            if p.poll() is None:
                p.send_signal(sig)
            else:
                phase = "exited_before_signal"
        else:
            phase = "exception"
        try:
            _, err = p.communicate(timeout=timeout)
            hung = False
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
            hung = True
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    torque = [i for i in config.ids if emu.get(i, "torque_enable")]
    return {
        "mode": mode,
        "command": command,
        "phase": phase,
        "returncode": p.returncode,
        "hung": hung,
        "torque_on": torque,
        "seconds": round(time.monotonic() - t0, 3),
        "stderr_tail": (err or "")[-400:] if torque or hung else "",
    }


def _wait_ready(p, emu, config, command: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and p.poll() is None:
        if command == "servo_child":
            ready, _, _ = select.select([p.stdout], [], [], 0.05)
            if ready and "ready" in (p.stdout.readline() or ""):
                return True
        else:
            if _all_torque(emu, config):
                return True
            time.sleep(0.02)
    return False
