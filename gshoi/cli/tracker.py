"""``gshoi tracker probe``: read a hand tracker for a few seconds, print stats, save a pose track.

Argument parsing only; the handler imports :mod:`hardware.trackers.probe` when it runs.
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


def _cmd_probe(args: argparse.Namespace) -> int:
    from gshoi.io import json_default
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
        fit_method=args.fit_method,
    )
    if track is not None and args.out:
        report["out"] = str(track.save(args.out))
    print(json.dumps(report, indent=2, default=json_default))
    if track is None:
        why = report.get("hint") or "is the device connected?"  # the tracker says why when it knows
        raise NoResponseError(
            f"no {args.side} hand frames from {args.tracker!r} in {args.seconds} s (see the stats above): "
            f"{why}; for a dry run, start `gshoi emulate leap` or `gshoi emulate glove`"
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
    p.add_argument("--fit", action="store_true", help="fit the OpenHand pose to the frames (streaming IK)")
    p.add_argument(
        "--fit-method", choices=("stream", "fit_pose"), default="stream", help="IK: streaming or fit_pose"
    )
    p.add_argument("--side", choices=("right", "left"), default="right", help="which hand to record")
    p.add_argument("--fit-window", type=int, default=16, help="frames per warm-started fit window")
    p.add_argument("--smooth", type=float, default=0.01, help="fit_pose smoothness weight")
    p.add_argument("--iterations", type=int, default=20, help="fit_pose iterations per window")
    p.set_defaults(func=_cmd_probe)
