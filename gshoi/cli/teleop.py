"""``gshoi teleop``: drive a robot hand from a hand tracker, live, safe, recorded and replayable.

Argument parsing and wiring only (the composition root, docs/architecture.md): the loop is
:mod:`hardware.teleop`, imported when the command runs. ``--tracker replay:REC.gstl`` replays a
recording in stepped mode (its recorded ticks, the same commands); ``replay:TRACK.npz`` steps
through a pose track at ``--rate``. ``--seconds``, SIGINT and SIGTERM end the run cleanly: the
control thread stops, torque goes off, the recording is closed and the stats are written;
a run stopped by a signal exits 3 (``gshoi: stopped: ...``), like ``gshoi dataset make``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
from pathlib import Path

log = logging.getLogger(__name__)

DEFAULT_HAND = Path(__file__).resolve().parents[2] / "configs" / "leap_hand.yaml"


def parse_object_pose(text: str):
    """``"X,Y,Z,RX,RY,RZ"`` (metres; axis-angle rotation vector, radians) → the object's [4, 4]
    pose in the tracker's frame."""
    import numpy as np

    from gshoi.errors import GshoiError

    try:
        v = np.array([float(x) for x in text.split(",")], dtype=np.float64)
    except ValueError:
        v = np.array([])
    if v.shape != (6,) or not np.isfinite(v).all():
        raise GshoiError(f"--object-pose {text!r}: give six numbers X,Y,Z,RX,RY,RZ (m, axis-angle rad)")
    theta = float(np.linalg.norm(v[3:]))
    R = np.eye(3)
    if theta > 0:
        k = v[3:] / theta
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * K @ K
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = R, v[:3]
    return M


def _settings(args, recorded: dict | None):
    from gshoi.config import update_dataclass
    from hardware.teleop.config import TeleopConfig

    if args.config:
        cfg = TeleopConfig.from_yaml(args.config)
    elif recorded is not None:
        cfg = TeleopConfig.from_dict(recorded, "the recording's settings")
    else:
        cfg = TeleopConfig()
    flags = {"rate_hz": args.rate, "filter": args.filter, "denoise": args.denoise, "side": args.side}
    return update_dataclass(cfg, {k: v for k, v in flags.items() if v is not None}, "command line")


def _denoise_fn(args, cfg):
    import numpy as np

    from gshoi.denoiser import Denoiser
    from gshoi.errors import GshoiError
    from gshoi.gaussians.ply import read_ply
    from hardware.retarget import LeapRetargeter
    from hardware.servo.config import load_servo_config
    from hardware.servo.playback import leap_to_config
    from hardware.teleop.denoise import make_denoise_fn

    if not args.object:
        raise GshoiError("--denoise trigger needs --object OBJ.ply (the object's Gaussians)")
    if not str(args.object).lower().endswith(".ply"):
        raise GshoiError(
            f"--object {args.object}: teleop takes object Gaussians (.ply); fit them with `gshoi object fit`"
        )
    gaussians = read_ply(args.object)
    hand_cfg = load_servo_config(args.hand)
    rt = LeapRetargeter()

    def to_target(kp: np.ndarray) -> np.ndarray:
        rt.reset()  # a cold start: the result does not depend on earlier triggers
        return leap_to_config(rt.retarget(kp, side=cfg.side)[None], hand_cfg)[0]

    pose = parse_object_pose(args.object_pose) if args.object_pose else None
    return make_denoise_fn(Denoiser(args.checkpoint), gaussians, to_target, object_pose=pose, side=cfg.side)


@contextlib.contextmanager
def _signals_stop(loop, servo):
    """SIGINT/SIGTERM: the first asks the loop to stop (torque off follows at once); a second
    disables torque from the handler and raises KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen = []

    def handler(signum, frame):
        name = signal.Signals(signum).name
        seen.append(name)
        if len(seen) == 1:
            loop.request_stop(f"{name} received")
            return
        log.warning("second %s: emergency torque off", name)
        with contextlib.suppress(Exception):
            servo._emergency_stop()
            servo.torque_enabled = False
        raise KeyboardInterrupt

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _stdin_trigger(loop) -> None:
    """A line on stdin (Enter) toggles the trigger: denoise and hold, then release."""

    def run() -> None:
        for _line in sys.stdin:
            loop.toggle()

    threading.Thread(target=run, name="teleop-stdin", daemon=True).start()


def _first_seconds(steps, seconds: float | None):
    """The steps of the first ``seconds`` (all of them for None)."""
    t0 = None
    for step in steps:
        t0 = step.t if t0 is None else t0
        if seconds is not None and step.t - t0 > seconds:
            return
        yield step


def _cmd_teleop(args: argparse.Namespace) -> int:
    import numpy as np

    from gshoi.errors import GshoiError, Stopped
    from gshoi.io import atomic_write, json_safe
    from gshoi.versions import with_versions
    from hardware.servo.config import load_servo_config
    from hardware.servo.factory import open_servo, parse_servo_spec
    from hardware.teleop.loop import TeleopLoop
    from hardware.trackers.factory import open_tracker
    from hardware.trackers.replay import ReplayTracker

    if args.denoise == "online":
        raise GshoiError(
            "--denoise online is not available yet: it needs the causal denoiser (the denoiser v2 issue); "
            "use --denoise trigger, or --filter oneeuro for smoothing"
        )
    tracker = open_tracker(args.tracker)
    recording = getattr(tracker, "recording", None)
    cfg = _settings(args, None if recording is None else recording.header.get("config"))
    hand_cfg = load_servo_config(args.hand)
    kind, _, _ = parse_servo_spec(args.servo)
    start = None
    if recording is not None and kind in ("none", "sim"):
        start = np.asarray(recording.header["start_position"], dtype=np.float64)
        if start.shape != (hand_cfg.num_joints,):
            raise GshoiError(
                f"{recording.path}: recorded for {start.size} joints, {args.hand} has {hand_cfg.num_joints}"
            )
    if kind == "none":
        from hardware.servo.null import NullServoHand

        servo = NullServoHand(hand_cfg, initial=start)
    elif kind == "sim":
        from hardware.servo.sim import SimServoHand

        servo = SimServoHand(hand_cfg, initial=start)
    else:
        servo = open_servo(args.servo, hand_cfg)
    denoise_fn = _denoise_fn(args, cfg) if cfg.denoise == "trigger" else None
    header = {"tracker": args.tracker, "servo": args.servo, "hand": str(args.hand)}
    loop = TeleopLoop(
        tracker, servo, cfg, denoise_fn=denoise_fn, record=args.record, header=header, status=not args.quiet
    )
    stats = None
    try:
        with _signals_stop(loop, servo):
            if isinstance(tracker, ReplayTracker):
                from hardware.teleop.replay import steps_from_recording, steps_from_tracker

                if recording is not None:
                    steps = steps_from_recording(recording)
                else:
                    steps = steps_from_tracker(tracker, cfg.rate_hz)
                steps = _first_seconds(steps, args.seconds)
                stats = loop.run_stepped(
                    steps, pace=not args.fast, start_position=start, recorded_events=recording is not None
                )
            else:
                with loop:
                    if cfg.denoise == "trigger" and not args.no_stdin:
                        _stdin_trigger(loop)
                    loop.wait(args.seconds)
                stats = loop.stats()
    finally:
        if stats is None:
            stats = loop.stats()
            stats["error"] = True
        text = json.dumps(with_versions(json_safe(stats)), indent=1, default=str)
        if args.stats:
            atomic_write(args.stats, text + "\n")
    print(text)
    reason = loop.stop_reason or ""
    if reason.startswith("SIG"):
        raise Stopped(f"{reason}; torque off, stats written")
    return 0


def register(subparsers) -> None:
    """Add ``gshoi teleop``."""
    p = subparsers.add_parser(
        "teleop",
        help="drive a robot hand from a hand tracker (IK, retargeting, safety, record/replay)",
        description="The teleop loop: tracker → streaming IK → (One Euro) → LEAP retargeting → "
        "(trigger denoise) → safety → servo hand, at a fixed rate; see docs/teleop.md.",
    )
    p.add_argument(
        "--tracker", required=True, help="tracker spec (as `gshoi tracker probe`), or replay:REC.gstl"
    )
    p.add_argument("--servo", required=True, help="dynamixel:PORT[@BAUD], dynamixel, sim or none")
    p.add_argument(
        "--hand", default=str(DEFAULT_HAND), help="servo-hand YAML (default configs/leap_hand.yaml)"
    )
    p.add_argument("--config", help="teleop settings YAML (hardware.teleop.config.TeleopConfig)")
    p.add_argument("--object", help="object Gaussians (.ply) for --denoise trigger")
    p.add_argument(
        "--object-pose", help="X,Y,Z,RX,RY,RZ: the object's pose in the tracker frame (m, axis-angle)"
    )
    p.add_argument("--checkpoint", help="denoiser checkpoint directory (default: the shipped one)")
    p.add_argument("--denoise", choices=("off", "trigger", "online"), default=None, help="default off")
    p.add_argument("--filter", choices=("off", "oneeuro"), default=None, help="default off")
    p.add_argument(
        "--side", choices=("right", "left"), default=None, help="the hand that drives (default right)"
    )
    p.add_argument("--rate", type=float, default=None, help="control rate in Hz (default 120)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--record", help="write a recording (.gstl) here")
    p.add_argument("--stats", help="write the stats JSON here")
    p.add_argument("--fast", action="store_true", help="replays: run as fast as possible, not in real time")
    p.add_argument("--quiet", action="store_true", help="no live status line on stderr")
    p.add_argument(
        "--no-stdin", action="store_true", help="--denoise trigger: do not read triggers from stdin"
    )
    p.set_defaults(func=_cmd_teleop)
