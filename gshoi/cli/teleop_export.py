"""``gshoi teleop-export REC.gstl OUT.mcap``: a teleop recording as MCAP, for Foxglove.

Argument parsing only; the handler imports :mod:`hardware.teleop.export_mcap` (and through it
the optional ``mcap`` package, ``pip install 'gshoi[mcap]'``) when it runs.
"""

from __future__ import annotations

import argparse
import json


def _cmd_export(args: argparse.Namespace) -> int:
    from hardware.teleop.export_mcap import recording_to_mcap

    print(json.dumps(recording_to_mcap(args.recording, args.out), indent=1))
    return 0


def register(subparsers) -> None:
    """Add ``teleop-export``."""
    p = subparsers.add_parser(
        "teleop-export",
        help="convert a teleop recording (.gstl) to MCAP (Foxglove)",
        description="Write a `gshoi teleop --record` recording as MCAP with JSON messages: tracker "
        "frames and a 3D hand (foxglove.SceneUpdate), ticks, IK and denoised poses, servo targets and "
        "commands, events (docs/formats.md, 'MCAP export'). A torn tail exports what is readable. "
        "Needs pip install 'gshoi[mcap]'.",
    )
    p.add_argument("recording", help="the recording (.gstl)")
    p.add_argument("out", help="the MCAP file to write (.mcap; replaced atomically)")
    p.set_defaults(func=_cmd_export)
