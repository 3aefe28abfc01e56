"""``gshoi servo scan|play``: DYNAMIXEL bus scan and pose-track playback on a servo hand.

Argument parsing only; the handlers import :mod:`hardware.servo.scan` and
:mod:`hardware.servo.playback` when they run.
"""

from __future__ import annotations

import argparse
import json
import logging

log = logging.getLogger(__name__)


# --- gshoi servo scan ------------------------------------------------------------------------------
def cmd_scan(args: argparse.Namespace) -> int:
    from hardware.servo.scan import scan_bus

    res = scan_bus(args.port, args.baud, individual=args.individual, progress=not args.json)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    if res.get("note"):
        log.warning("%s", res["note"])
    if not res["servos"]:
        print(
            f"no servos found on {args.port} at {args.baud} baud "
            "(check power and baud rate: factory default is 57600; or try --individual)"
        )
        return 1
    print(f"{'ID':>3}  {'model':<12} {'number':>6} {'firmware':>8} {'mode':>4} {'torque':>6} {'position':>8}")
    for s in res["servos"]:
        mode = "?" if s["operating_mode"] is None else s["operating_mode"]
        torque = {None: "?", 0: "off", 1: "on"}.get(s["torque_enable"], s["torque_enable"])
        pos = "?" if s["present_position"] is None else s["present_position"]
        print(
            f"{s['id']:>3}  {s['model']:<12} {s['model_number']:>6} {s['firmware']:>8} "
            f"{mode:>4} {torque:>6} {pos:>8}"
        )
    print(
        f"{len(res['servos'])} servo(s) on {args.port} at {args.baud} baud "
        f"({res['method']}, {res['seconds']} s)"
    )
    return 0


# --- gshoi servo play ------------------------------------------------------------------------------
def cmd_play(args: argparse.Namespace) -> int:
    from hardware.servo.factory import parse_servo_spec
    from hardware.servo.playback import play_track

    make_plant = None
    if parse_servo_spec(args.servo)[0] == "sim":
        from gshoi.cli.teleop import make_sim_plant

        make_plant = make_sim_plant
    res = play_track(
        args.servo,
        args.config,
        args.track,
        rate=args.rate,
        loops=args.loops,
        retargeter=args.retargeter,
        progress=True,
        make_plant=make_plant,
    )
    text = json.dumps(res, indent=2)
    if args.out:
        from gshoi.io import atomic_write

        atomic_write(args.out, text + "\n")
    print(text)
    return 0


def register(subparsers) -> None:
    """Add ``servo scan`` and ``servo play`` to the top-level ``gshoi`` sub-parsers."""
    servo = subparsers.add_parser("servo", help="servo robot hands: scan a DYNAMIXEL bus, play a pose track")
    ssub = servo.add_subparsers(dest="servo_command", required=True)
    scan = ssub.add_parser("scan", help="list the DYNAMIXEL servos on a port (ID, model, firmware)")
    scan.add_argument("--port", required=True, help="serial port, e.g. /dev/ttyUSB0 (or an emulator's pty)")
    scan.add_argument("--baud", type=int, default=4_000_000, help="baud rate (LEAP hand: 4000000)")
    scan.add_argument("--individual", action="store_true", help="ping IDs 0-252 one by one (slow, thorough)")
    scan.add_argument("--json", action="store_true", help="machine-readable output")
    scan.set_defaults(func=cmd_scan)
    play = ssub.add_parser("play", help="retarget a pose track to the robot hand and stream it")
    play.add_argument(
        "--servo",
        required=True,
        help="dynamixel:PORT[@BAUD], dynamixel (port from config), sim (the MuJoCo LEAP hand) or "
        "sim-kinematic (first-order dynamics)",
    )
    play.add_argument("--config", required=True, help="hand YAML, e.g. configs/leap_hand.yaml")
    play.add_argument("--track", required=True, help="pose track .npz")
    play.add_argument("--rate", type=float, default=None, help="stream rate in Hz (default: the track's fps)")
    play.add_argument("--loops", type=int, default=1, help="play the track this many times")
    play.add_argument("--retargeter", choices=("auto", "leap", "fallback"), default="auto")
    play.add_argument("--out", help="write the stats JSON here")
    play.set_defaults(func=cmd_play)
