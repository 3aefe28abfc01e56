"""``gshoi sim-eval`` (physical checks of a pose track) and ``gshoi sim-grasp`` (a constructed grasp).

The lead wires :func:`register` into ``gshoi/cli.py``; handlers return an exit code and raise
:class:`~gshoi.errors.GshoiError` for user errors.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from pathlib import Path

from gshoi.errors import GshoiError
from gshoi.versions import installed_versions

log = logging.getLogger(__name__)


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def print_table(report: dict, out=None) -> None:
    """A per-frame table plus the aggregate row."""
    out = out or sys.stdout
    head = (
        f"{'frame':>6} {'sim_disp_mm':>12} {'success_6dir':>13} {'pen_max_mm':>11} {'pen_mean_mm':>12} "
        f"{'iv_cm3':>8}"
    )
    print(head, file=out)
    for f in report["frames"]:
        six = f["success_6dir"]
        print(
            f"{f['frame']:>6} {_fmt(f['sim_disp_mm'], '12.2f')} {round(6 * six):>9d}/6  "
            f"{_fmt(f['pen_max_mm'], '11.2f')} {_fmt(f['pen_mean_mm'], '12.2f')} {_fmt(f['iv_cm3'], '8.3f')}",
            file=out,
        )
    a = report["aggregate"]
    print("-" * len(head), file=out)
    print(
        f"{'mean':>6} {_fmt(a['sim_disp_mm']['mean'], '12.2f')} {_fmt(a['success_6dir']['mean'], '13.3f')} "
        f"{_fmt(a['pen_max_mm']['mean'], '11.2f')} {_fmt(a['pen_mean_mm']['mean'], '12.2f')} "
        f"{_fmt(a['iv_cm3']['mean'], '8.3f')}",
        file=out,
    )
    c = report["counts"]
    print(
        f"{c['frames']} frame(s); all six directions held in {c['all_six_succeed']}; "
        f"diverged {c['diverged']}; object {report['object']['name']} "
        f"({report['object']['mass_kg'] * 1e3:.0f} g, {report['object']['hulls']} convex piece(s))",
        file=out,
    )


def _config(args):
    from sim.config import load_config

    overrides: dict = {}
    if getattr(args, "duration", None) is not None:
        overrides.setdefault("stability", {})["duration_s"] = args.duration
    if getattr(args, "pitch", None) is not None:
        overrides.setdefault("penetration", {})["voxel_pitch_mm"] = args.pitch
    if getattr(args, "cache_dir", None):
        overrides.setdefault("object", {})["cache_dir"] = args.cache_dir
    return load_config(args.config, overrides)


def cmd_sim_eval(args: argparse.Namespace) -> int:
    """Run the physical checks on a track and write the JSON report."""
    from gshoi.data.track import PoseTrack
    from sim.evaluate import evaluate_track, hand_for_track
    from sim.objects import load_object

    cfg = _config(args)
    track = PoseTrack.load(args.track)
    hand = hand_for_track(track, args.model)
    obj = load_object(args.object, cfg.object, repair=args.repair)
    report = evaluate_track(
        track,
        obj,
        hand=hand,
        frames=args.frames,
        workers=args.workers,
        config=cfg,
        progress=not args.no_progress,
    )
    report["command"] = " ".join(["gshoi", *map(shlex.quote, getattr(args, "argv", None) or sys.argv[1:])])
    report["track"] = str(args.track)
    report["versions"] = installed_versions()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    print_table(report)
    if args.picture:
        path, backend = render_frame(track, obj, report["frames"][0]["frame"], hand, cfg, args.picture)
        print(f"picture: {path} ({backend})")
    print(f"wrote {out}")
    return 0


def render_frame(track, obj, frame: int, hand, cfg, path) -> tuple[Path, str]:
    """PNG of one frame's scene at its initial pose."""
    import mujoco

    from sim.render import render_scene
    from sim.scene import apply_frame, build_scene, frame_states

    scene = build_scene(hand, obj, track.shape, cfg)
    state = frame_states(hand, track.pose.numpy()[[frame]], track.trans[[frame]], track.shape)[0]
    data = mujoco.MjData(scene.model)
    apply_frame(scene, data, state)
    return render_scene(scene, data, path)


def cmd_sim_grasp(args: argparse.Namespace) -> int:
    """Construct a wrap grasp of an object and save it as a one-frame pose track."""
    import numpy as np

    from gshoi.data.track import PoseTrack
    from gshoi.hand import load_hand
    from sim.grasps import side_grasp
    from sim.objects import load_mesh

    mesh, name, _ = load_mesh(args.object, repair=args.repair)
    if args.scale != 1.0:
        mesh = mesh.copy()
        mesh.apply_scale(args.scale)
    hand = load_hand(args.model, args.side)
    pose, trans = side_grasp(hand, mesh, approach=args.approach, height=args.height)
    track = PoseTrack.from_pose(hand, pose[None], trans[None], object_id=name)
    track.save(args.out)
    if args.mesh_out:
        Path(args.mesh_out).parent.mkdir(parents=True, exist_ok=True)
        mesh.export(args.mesh_out)
    deg = np.degrees(hand.pose_to_euler(pose[None])[0, :, 2].numpy())
    print(f"wrote {args.out}: {name} grasp, flexion (deg) {np.round(deg).astype(int).tolist()}")
    return 0


def register(subparsers) -> None:
    """Add ``sim-eval`` and ``sim-grasp`` to the main CLI's subparsers."""
    from gshoi.data.object_spec import SPEC_HELP, add_repair_option

    p = subparsers.add_parser(
        "sim-eval", help="physical grasp checks in MuJoCo (displacement, 6 directions, penetration)"
    )
    p.add_argument("--object", required=True, help=f"the object: {SPEC_HELP} (metres)")
    add_repair_option(p)
    p.add_argument("--track", required=True, help="pose track .npz in the object's frame")
    p.add_argument("--frames", default="all", help="all, last or a frame index K (default all)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--out", required=True, help="JSON report path")
    p.add_argument("--config", default=None, help="simulation YAML (default configs/sim.yaml)")
    p.add_argument("--model", default=None, help="hand model for MANO tracks: a MANO .pkl path")
    p.add_argument("--duration", type=float, default=None, help="seconds simulated per direction")
    p.add_argument("--pitch", type=float, default=None, help="voxel pitch (mm) of the intersection volume")
    p.add_argument("--cache-dir", default=None, help="where convex decompositions are cached")
    p.add_argument("--picture", default=None, help="also write a PNG of the first evaluated frame")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sim_eval)

    g = subparsers.add_parser(
        "sim-grasp", help="construct a grasp of an object (fingers fitted to its surface)"
    )
    g.add_argument("--object", required=True, help=f"the object: {SPEC_HELP} (metres)")
    add_repair_option(g)
    g.add_argument("--out", required=True, help="pose track .npz to write")
    g.add_argument("--approach", default="+x", help="object side the palm rests on: ±x or ±y (default +x)")
    g.add_argument(
        "--height", type=float, default=0.5, help="palm height as a fraction of the object's (0…1)"
    )
    g.add_argument("--scale", type=float, default=1.0, help="scale the object first")
    g.add_argument("--mesh-out", default=None, help="write the (scaled) object mesh here")
    g.add_argument("--model", default="openhand", help="'openhand' or a MANO .pkl path")
    g.add_argument("--side", choices=("right", "left"), default="right")
    g.set_defaults(func=cmd_sim_grasp)


def main(argv=None) -> int:
    """Stand-alone entry (``python -m sim.cli``) until the main CLI wires :func:`register`."""
    parser = argparse.ArgumentParser(prog="gshoi")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except GshoiError as exc:
        print(f"gshoi: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
