"""``gshoi teleop``: drive a robot hand from a hand tracker, live, safe, recorded and replayable.

Argument parsing and wiring only (the composition root, docs/architecture.md): the loop is
:mod:`hardware.teleop`, imported when the command runs. ``--tracker replay:REC.gstl`` replays a
recording in stepped mode (its recorded ticks, the same commands); ``replay:TRACK.npz`` steps
through a pose track at ``--rate``. ``--servo sim`` injects the MuJoCo LEAP hand of
:mod:`sim.leap_hand` (with ``--object`` in its scene) into the hardware layer's servo adapter
(:mod:`hardware.servo.plant`); ``--video`` renders it (:mod:`sim.video`); ``--force-feedback``
drives a LucidGloves glove from the contact depth (:mod:`hardware.teleop.haptics`); ``--view
rerun[:FILE.rrd]`` shows the run live in rerun (:mod:`hardware.teleop.viz`).
``--seconds``, SIGINT and SIGTERM end the run cleanly: the control thread stops, torque goes
off, the recording is closed and the stats are written; a run stopped by a signal exits 3
(``gshoi: stopped: ...``), like ``gshoi dataset make``.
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


def is_gaussian_ply(path: str | Path) -> bool:
    """Whether ``path`` is a Gaussian PLY (3DGS/2DGS properties), not a mesh PLY."""
    if not str(path).lower().endswith(".ply") or not Path(path).is_file():
        return False
    from gshoi.errors import GshoiError
    from gshoi.gaussians.ply import read_ply_header

    try:
        header = read_ply_header(path)
    except (GshoiError, OSError, ValueError):
        return False
    names = {n for e in header.elements if e.name == "vertex" for n, _ in e.properties}
    return {"opacity", "f_dc_0"} <= names


def split_objects(specs: list[str] | None) -> tuple[str | None, str | None]:
    """``--object`` values → (object spec of the mesh, Gaussian PLY): at most one of each.

    A Gaussian ``.ply`` is for ``--denoise trigger``; anything else is an object spec
    (``shape:NAME``, ``FAMILY-NNNN``, a mesh file; docs/objects.md) for the ``sim`` scene and the
    force feedback's signed distance. The spec is parsed here, so a typo fails before the run.
    """
    from gshoi.data.object_spec import parse_object_spec
    from gshoi.errors import GshoiError

    mesh = gaussians = None
    for spec in specs or []:
        if is_gaussian_ply(spec):
            if gaussians is not None:
                raise GshoiError(f"--object {spec}: a second Gaussian .ply (first: {gaussians})")
            gaussians = spec
        else:
            parse_object_spec(spec)
            if mesh is not None:
                raise GshoiError(f"--object {spec}: a second object mesh (first: {mesh})")
            mesh = spec
    return mesh, gaussians


def make_sim_plant(hand_cfg, object_spec: str | None = None, object_pose=None):
    """The MuJoCo LEAP hand (:class:`sim.leap_hand.LeapHandSim`) for ``hand_cfg``'s joints, built from
    ``hardware/robots/leap_hand.yaml``, with ``object_spec`` at ``object_pose`` (palm frame).
    Without MuJoCo: a clear error naming the extra and ``--servo sim-kinematic``."""
    from gshoi.errors import GshoiError, MissingDependencyError, require

    try:
        require("mujoco", "sim")
    except MissingDependencyError as exc:
        raise GshoiError(
            f"--servo sim is the MuJoCo LEAP hand and {exc}; or use --servo sim-kinematic "
            "(first-order servo dynamics, no physics)"
        ) from exc
    from hardware.robots.chain import load_robot_spec
    from hardware.robots.leap_hand import LEAP_YAML
    from sim.leap_hand import LeapHandSim, build_leap_model

    model = build_leap_model(load_robot_spec(LEAP_YAML), object_spec, object_pose)
    return LeapHandSim(model, hand_cfg.joint_names)


class _LoopClock:
    """The simulated hand's clock: the loop's tick time (recorded times in a replay, so ``--fast``
    simulates the recorded timing), the monotonic clock before the first tick."""

    def __init__(self) -> None:
        self.loop = None

    def __call__(self) -> float:
        import time

        t = None if self.loop is None else self.loop._t_last
        return time.monotonic() if t is None else t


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


def _denoise_fn(args, cfg, gaussians_path: str | None):
    import numpy as np

    from gshoi.denoiser import Denoiser
    from gshoi.errors import GshoiError
    from gshoi.gaussians.ply import read_ply
    from hardware.retarget import LeapRetargeter
    from hardware.servo.config import load_servo_config
    from hardware.servo.playback import leap_to_config
    from hardware.teleop.denoise import make_denoise_fn

    if not gaussians_path:
        raise GshoiError(
            "--denoise trigger needs --object OBJ.ply (the object's Gaussians; fit them from a mesh with "
            "`gshoi object fit`)"
        )
    gaussians = read_ply(gaussians_path)
    hand_cfg = load_servo_config(args.hand)
    rt = LeapRetargeter()

    def to_target(kp: np.ndarray) -> np.ndarray:
        rt.reset()  # a cold start: the result does not depend on earlier triggers
        return leap_to_config(rt.retarget(kp, side=cfg.side)[None], hand_cfg)[0]

    pose = parse_object_pose(args.object_pose) if args.object_pose else None
    return make_denoise_fn(Denoiser(args.checkpoint), gaussians, to_target, object_pose=pose, side=cfg.side)


def _online_fn(args, gaussians_path: str | None):
    from gshoi.errors import GshoiError
    from gshoi.gaussians.ply import read_ply
    from gshoi.online import OnlineDenoiser
    from hardware.teleop.denoise import make_online_fn

    if not gaussians_path:
        raise GshoiError(
            "--denoise online needs --object OBJ.ply (the object's Gaussians; fit them from a mesh with "
            "`gshoi object fit`)"
        )
    pose = parse_object_pose(args.object_pose) if args.object_pose else None
    return make_online_fn(OnlineDenoiser(read_ply(gaussians_path), args.checkpoint), object_pose=pose)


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


def force_feedback_config(config_path: str | None):
    """:class:`hardware.teleop.haptics.ForceFeedbackConfig` from the ``force_feedback:`` section of
    ``--config`` (with the loop's settings under ``teleop:``), else the defaults."""
    from gshoi.config import dataclass_from_dict, read_yaml
    from hardware.teleop.haptics import ForceFeedbackConfig

    if not config_path:
        return ForceFeedbackConfig()
    data = read_yaml(config_path, "teleop config")
    section = data.get("force_feedback") if isinstance(data, dict) else None
    if section is None:
        return ForceFeedbackConfig()
    return dataclass_from_dict(ForceFeedbackConfig, section, f"{config_path}: force_feedback")


def _force_feedback(tracker, servo, kind: str, mesh_spec: str, pose, config_path: str | None):
    """The force-feedback worker and its control-thread observer: sim contacts (``--servo sim``) or
    the tracked fingertips against the object's signed distance (any other servo)."""
    from hardware.teleop.haptics import FingertipSdfDepth, ForceFeedback, sim_forces

    cfg = force_feedback_config(config_path)
    if kind == "sim":
        chains = servo.plant.lm.chain_names
        ff = ForceFeedback(tracker.send_force_feedback, None, cfg)

        def observer(t, command, kp) -> None:
            ff.publish(sim_forces(servo.contact_forces(), chains, cfg.full_force_n))

        return ff, observer
    from gshoi.data.object_spec import load_object_mesh
    from hardware.teleop.haptics import GridSdf

    depth = FingertipSdfDepth(GridSdf.of(load_object_mesh(mesh_spec)), pose, cfg.pad_radius_m)
    ff = ForceFeedback(tracker.send_force_feedback, depth.forces(cfg.full_depth_m), cfg)

    def observer(t, command, kp) -> None:
        if kp is not None:
            ff.publish(kp)

    return ff, observer


def _video_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give WIDTHxHEIGHT, e.g. 320x240") from None
    return w, h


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

    kind, _, _ = parse_servo_spec(args.servo)
    mesh_spec, gaussians_path = split_objects(args.object)
    pose = parse_object_pose(args.object_pose) if args.object_pose else None
    if args.video:
        if kind != "sim":
            raise GshoiError("--video renders the MuJoCo hand: use it with --servo sim")
        import os

        os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen, no display needed (before mujoco loads)
        os.environ.setdefault("LP_NUM_THREADS", "1")  # a software GL leaves the control thread a core
        from sim.video import check_video_path

        check_video_path(args.video)
    if args.view:
        from hardware.teleop.viz import parse_view_spec

        view_save = parse_view_spec(args.view)
    tracker = open_tracker(args.tracker)
    if args.force_feedback and not hasattr(tracker, "send_force_feedback"):
        raise GshoiError(
            f"--force-feedback: tracker {args.tracker!r} takes no force feedback; use a LucidGloves glove "
            "(lucidgloves:PORT)"
        )
    if args.force_feedback and mesh_spec is None:
        raise GshoiError("--force-feedback needs the object: --object shape:NAME, FAMILY-NNNN or a mesh file")
    recording = getattr(tracker, "recording", None)
    cfg = _settings(args, None if recording is None else recording.header.get("config"))
    hand_cfg = load_servo_config(args.hand)
    start = None
    if recording is not None and kind in ("none", "sim", "sim-kinematic"):
        start = np.asarray(recording.header["start_position"], dtype=np.float64)
        if start.shape != (hand_cfg.num_joints,):
            raise GshoiError(
                f"{recording.path}: recorded for {start.size} joints, {args.hand} has {hand_cfg.num_joints}"
            )
    if kind == "none":
        from hardware.servo.null import NullServoHand

        servo = NullServoHand(hand_cfg, initial=start)
    elif kind == "sim-kinematic":
        from hardware.servo.sim import SimServoHand

        servo = SimServoHand(hand_cfg, initial=start)
    elif kind == "sim":
        from hardware.servo.plant import PlantServoHand

        plant = make_sim_plant(hand_cfg, mesh_spec, pose)
        sim_clock = _LoopClock()
        servo = PlantServoHand(hand_cfg, plant, clock=sim_clock, initial=start)
    else:
        servo = open_servo(args.servo, hand_cfg)
    denoise_fn = _denoise_fn(args, cfg, gaussians_path) if cfg.denoise == "trigger" else None
    online_fn = _online_fn(args, gaussians_path) if cfg.denoise == "online" else None
    header = {"tracker": args.tracker, "servo": args.servo, "hand": str(args.hand)}
    observers, extras = [], {}
    video = ff = view = None
    if args.video:
        from sim import constants as SC
        from sim.video import SimVideo

        video = SimVideo(
            plant.model,
            args.video,
            fps=args.video_fps,
            size=args.video_size,
            camera=SC.LEAP_CAMERA,
            block=isinstance(tracker, ReplayTracker),  # a stepped replay has no deadline: keep every frame
        )
        observers.append(lambda t, command, kp: video.offer(t, plant.snapshot))
    if args.force_feedback:
        ff, observer = _force_feedback(tracker, servo, kind, mesh_spec, pose, args.config)
        observers.append(observer)
    if args.view:
        from hardware.teleop.viz import make_view

        view = make_view(
            view_save,
            hand_cfg.joint_names,
            tracker=tracker,
            side=cfg.side,
            object_spec=mesh_spec,
            gaussians_path=gaussians_path,
            object_pose=pose,
        )
        observers.append(view)
    loop = TeleopLoop(
        tracker,
        servo,
        cfg,
        denoise_fn=denoise_fn,
        online_fn=online_fn,
        record=args.record,
        header=header,
        status=not args.quiet,
        observers=observers,
    )
    if kind == "sim":
        sim_clock.loop = loop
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
                    try:
                        if ff is not None:
                            ff.start()
                        loop.wait(args.seconds)
                    finally:
                        if ff is not None:  # release the glove before the tracker closes
                            extras["force_feedback"] = ff.close()
                stats = loop.stats()
    finally:
        if video is not None:
            extras["video"] = video.close()
        if view is not None:
            extras["view"] = view.close()
        if stats is None:
            stats = loop.stats()
            stats["error"] = True
        stats.update(extras)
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
    p.add_argument(
        "--servo",
        required=True,
        help="dynamixel:PORT[@BAUD], dynamixel, sim (the MuJoCo LEAP hand), sim-kinematic (first-order "
        "servo dynamics, no MuJoCo) or none",
    )
    p.add_argument(
        "--hand", default=str(DEFAULT_HAND), help="servo-hand YAML (default configs/leap_hand.yaml)"
    )
    p.add_argument("--config", help="teleop settings YAML (hardware.teleop.config.TeleopConfig)")
    p.add_argument(
        "--object",
        action="append",
        help="the object, up to twice: an object spec (shape:NAME, FAMILY-NNNN or a mesh file) for the "
        "sim scene and force feedback, and/or its Gaussians (.ply) for --denoise trigger",
    )
    p.add_argument(
        "--object-pose",
        help="X,Y,Z,RX,RY,RZ: the object's pose (m, axis-angle) in the tracker frame; in the sim scene, "
        "whose world is the robot palm frame, the same pose places it relative to the palm",
    )
    p.add_argument(
        "--checkpoint",
        help="denoiser checkpoint dir or shipped:NAME (default: shipped j2gs; online: anchor_v2)",
    )
    p.add_argument("--denoise", choices=("off", "trigger", "online"), default=None, help="default off")
    p.add_argument("--filter", choices=("off", "oneeuro"), default=None, help="default off")
    p.add_argument(
        "--side", choices=("right", "left"), default=None, help="the hand that drives (default right)"
    )
    p.add_argument("--rate", type=float, default=None, help="control rate in Hz (default 120)")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long (default: until Ctrl-C)")
    p.add_argument("--record", help="write a recording (.gstl) here")
    p.add_argument("--video", help="--servo sim: write a video of the run (.gif; .mp4 with gshoi[video])")
    p.add_argument("--video-fps", type=float, default=15.0, help="video frames per second (default 15)")
    p.add_argument(
        "--video-size", type=_video_size, default=(320, 240), help="video WIDTHxHEIGHT (default 320x240)"
    )
    p.add_argument(
        "--view",
        help="rerun: a live view in the rerun viewer (spawned); rerun:FILE.rrd: save it (gshoi[viz])",
    )
    p.add_argument(
        "--force-feedback",
        action="store_true",
        help="LucidGloves: force feedback per finger from the contact depth with --object",
    )
    p.add_argument("--stats", help="write the stats JSON here")
    p.add_argument("--fast", action="store_true", help="replays: run as fast as possible, not in real time")
    p.add_argument("--quiet", action="store_true", help="no live status line on stderr")
    p.add_argument(
        "--no-stdin", action="store_true", help="--denoise trigger: do not read triggers from stdin"
    )
    p.set_defaults(func=_cmd_teleop)
