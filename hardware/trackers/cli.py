"""CLI registration for trackers: ``gshoi tracker probe`` and ``gshoi emulate leap|glove``.

Registration is argparse only; handlers call into :mod:`hardware.trackers.probe` and
:mod:`hardware.emulators.runner`, imported lazily.
"""

from __future__ import annotations

import argparse
import json
import logging

log = logging.getLogger(__name__)

SPEC_HELP = (
    "tracker spec: leap-ws:ws://127.0.0.1:6437/v6.json, leapc, lucidgloves:/dev/ttyUSB0@115200, "
    "hid:VID:PID:layout.yaml, replay:TRACK.npz, synthetic:SEED (options after '?', e.g. ?esp32=true)"
)


def _json_default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def _cmd_probe(args: argparse.Namespace) -> int:
    from hardware.errors import NoResponseError
    from hardware.trackers.probe import probe

    report, track = probe(
        args.tracker,
        args.seconds,
        side=args.side,
        fit=args.fit,
        fit_window=args.fit_window,
        smooth_weight=args.smooth,
        iterations=args.iterations,
    )
    if track is not None and args.out:
        report["out"] = str(track.save(args.out))
    print(json.dumps(report, indent=2, default=_json_default))
    if track is None:
        hint = "start one with `gshoi emulate leap` or `gshoi emulate glove` for a dry run"
        raise NoResponseError(
            f"no {args.side} hand frames from {args.tracker!r} in {args.seconds} s "
            f"(see the stats above); is the device connected? {hint}"
        )
    return 0


def register(subparsers) -> None:
    """Add ``tracker probe``."""
    tracker = subparsers.add_parser("tracker", help="hand trackers (Leap, gloves, replay, synthetic)")
    tsub = tracker.add_subparsers(dest="tracker_command", required=True)
    p = tsub.add_parser(
        "probe",
        help="connect, read for S seconds, print JSON stats, save a pose track",
        description="Read a tracker for a few seconds, print its statistics as JSON and save a PoseTrack "
        "whose keypoints are the tracker's own (metres, gshoi frame) with the fitted pose beside them.",
    )
    p.add_argument("--tracker", required=True, help=SPEC_HELP)
    p.add_argument("--seconds", type=float, default=2.0, help="how long to read (s)")
    p.add_argument("--out", help="write the PoseTrack .npz here")
    p.add_argument("--fit", action="store_true", help="fit the OpenHand pose to the frames (fit_pose)")
    p.add_argument("--side", choices=("right", "left"), default="right", help="which hand to record")
    p.add_argument("--fit-window", type=int, default=16, help="frames per warm-started fit window")
    p.add_argument("--smooth", type=float, default=0.01, help="fit_pose smoothness weight")
    p.add_argument("--iterations", type=int, default=20, help="fit_pose iterations per window")
    p.set_defaults(func=_cmd_probe)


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


def register_emulators(emulate_subparsers) -> None:
    """Add ``emulate leap`` and ``emulate glove``."""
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
