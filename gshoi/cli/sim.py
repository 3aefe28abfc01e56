"""``gshoi sim eval`` (physical checks of a pose track) and ``gshoi sim grasp`` (a constructed grasp).

Argument parsing and output only; the work is in :mod:`sim.evaluate`, :mod:`sim.constructed_grasp`
and :mod:`sim.render`, imported when a handler runs. ``sim-eval`` and ``sim-grasp`` are the
old spellings (hidden aliases in :mod:`gshoi.cli.main`).
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys

from gshoi.versions import installed_versions

log = logging.getLogger(__name__)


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
    from sim.evaluate import evaluate_track, hand_for_track, print_table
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
    from gshoi.io import atomic_write

    out = atomic_write(args.out, json.dumps(report, indent=1))
    print_table(report)
    if args.picture:
        from sim.render import render_track_frame

        path, backend = render_track_frame(track, obj, report["frames"][0]["frame"], hand, cfg, args.picture)
        print(f"picture: {path} ({backend})")
    print(f"wrote {out}")
    return 0


def cmd_sim_grasp(args: argparse.Namespace) -> int:
    """Construct a wrap grasp of an object and save it as a one-frame pose track."""
    import numpy as np

    from gshoi.data.track import PoseTrack
    from gshoi.hand import load_hand
    from sim.constructed_grasp import side_grasp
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
        from gshoi.io import atomic_path

        with atomic_path(args.mesh_out) as tmp:
            mesh.export(tmp)
    deg = np.degrees(hand.pose_to_euler(pose[None])[0, :, 2].numpy())
    print(f"wrote {args.out}: {name} grasp, flexion (deg) {np.round(deg).astype(int).tolist()}")
    return 0


def register(subparsers) -> None:
    """Add ``gshoi sim eval`` and ``gshoi sim grasp``."""
    from gshoi.data.object_spec import SPEC_HELP, add_repair_option

    sim = subparsers.add_parser("sim", help="MuJoCo: physical grasp checks and constructed grasps")
    ssub = sim.add_subparsers(dest="sim_command", required=True)
    p = ssub.add_parser(
        "eval", help="physical grasp checks in MuJoCo (displacement, 6 directions, penetration)"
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

    g = ssub.add_parser("grasp", help="construct a grasp of an object (fingers fitted to its surface)")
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
