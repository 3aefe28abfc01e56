"""``gshoi emulate dynamixel|leap|glove``: device emulators that speak the real protocols, for dry
runs and tests (a DYNAMIXEL bus or a glove on a pseudo-terminal, a Leap WebSocket server).

Argument parsing only; the handlers call :mod:`hardware.emulators.runner` when they run.
"""

from __future__ import annotations

import argparse
import json


def _dynamixel_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ids", default="0-15", help="servo IDs, e.g. 0-15 or 1,3,5-7")
    p.add_argument("--model", default="XC330-M288", help="X-series model (hardware.servo.xseries.MODELS)")
    p.add_argument("--baud", type=int, default=4_000_000, help="the servos' baud rate")
    p.add_argument(
        "--faults",
        default="",
        help="e.g. drop=0.05,crc=0.01,dead=3:7,latency_ms=2,jitter_ms=1,garbage=0.01,late=0.05,late_ms=40",
    )
    p.add_argument("--seed", type=int, default=0, help="fault RNG seed")
    p.add_argument("--tau", type=float, default=0.05, help="position time constant, s")
    p.add_argument("--return-delay", type=int, default=250, help="initial Return Delay Time(9), 2 us units")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")


def _cmd_emulate_dynamixel(args: argparse.Namespace) -> int:
    from hardware.emulators.runner import run_dynamixel

    stats = run_dynamixel(
        args.ids,
        model=args.model,
        baudrate=args.baud,
        faults=args.faults,
        seed=args.seed,
        time_constant_s=args.tau,
        return_delay_time=args.return_delay,
        seconds=args.seconds,
    )
    print(json.dumps({"emulator_stats": stats}), flush=True)
    return 0


def _register_dynamixel(emulate_subparsers) -> None:
    p = emulate_subparsers.add_parser("dynamixel", help="DYNAMIXEL Protocol 2.0 bus on a pseudo-terminal")
    _dynamixel_args(p)
    p.set_defaults(func=_cmd_emulate_dynamixel)


def _until(seconds: float) -> float | None:
    return seconds if seconds > 0 else None  # --seconds 0: until Ctrl-C


def _cmd_emulate_leap(args: argparse.Namespace) -> int:
    from hardware.emulators.runner import run_leap

    stats = run_leap(
        args.track,
        port=args.port,
        fps=args.fps,
        side=args.side,
        two_hands=args.two_hands,
        seed=args.seed,
        garbage_every=args.garbage_every,
        drop_every=args.drop_every,
        seconds=_until(args.seconds),
    )
    print(json.dumps(stats), flush=True)
    return 0


def _cmd_emulate_glove(args: argparse.Namespace) -> int:
    from hardware.emulators.runner import run_glove

    stats = run_glove(
        esp32=args.esp32,
        legacy=args.legacy,
        rate=args.rate,
        period=args.period,
        seed=args.seed,
        garbage_every=args.garbage_every,
        truncate_every=args.truncate_every,
        out_of_range_every=args.out_of_range_every,
        seconds=_until(args.seconds),
    )
    print(json.dumps(stats), flush=True)
    return 0


def _register_trackers(emulate_subparsers) -> None:
    leap = emulate_subparsers.add_parser("leap", help="a Leap v6 WebSocket server on 127.0.0.1")
    leap.add_argument("--port", type=int, default=6437, help="TCP port on 127.0.0.1 (0: any free port)")
    leap.add_argument("--track", help="PoseTrack .npz to serve (default: seeded synthetic motion)")
    leap.add_argument("--fps", type=float, default=110.0)
    leap.add_argument("--side", choices=("right", "left"), default="right")
    leap.add_argument("--two-hands", action="store_true", help="add the mirrored other hand")
    leap.add_argument("--seed", type=int, default=0, help="seed of the synthetic motion")
    leap.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (0: until Ctrl-C)")
    leap.add_argument("--garbage-every", type=int, default=0, help="send a garbage message every N frames")
    leap.add_argument("--drop-every", type=int, default=0, help="drop the connection every N frames")
    leap.set_defaults(func=_cmd_emulate_leap)

    glove = emulate_subparsers.add_parser("glove", help="a LucidGloves glove on a pseudo-terminal")
    glove.add_argument("--esp32", action="store_true", help="ESP32 range 0-4095 (default AVR 0-1023)")
    glove.add_argument("--legacy", action="store_true", help="legacy '&' encoding instead of alpha")
    glove.add_argument("--rate", type=float, default=100.0, help="lines per second")
    glove.add_argument("--period", type=float, default=2.0, help="open/close period of the curl script (s)")
    glove.add_argument("--seed", type=int, default=0)
    glove.add_argument("--seconds", type=float, default=0.0, help="stop after S seconds (0: until Ctrl-C)")
    glove.add_argument("--garbage-every", type=int, default=0)
    glove.add_argument("--truncate-every", type=int, default=0)
    glove.add_argument("--out-of-range-every", type=int, default=0)
    glove.set_defaults(func=_cmd_emulate_glove)


def register(subparsers) -> None:
    """Add ``gshoi emulate dynamixel|leap|glove``."""
    emulate = subparsers.add_parser("emulate", help="run a device emulator for dry runs and tests")
    esub = emulate.add_subparsers(dest="device", required=True)
    _register_dynamixel(esub)
    _register_trackers(esub)
