"""``gshoi evaluate``: score method tracks on a dataset split; JSON report + markdown table.

With ``--sim`` it imports :mod:`sim.evaluate` lazily and passes its six-direction test
(:func:`sim.evaluate.track_sim_metrics`) into :func:`gshoi.eval.dataset.evaluate_dataset`
as ``sim_fn``: the core never imports ``sim`` itself.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from gshoi.errors import GshoiError

__all__ = ["register", "run_evaluate"]

log = logging.getLogger(__name__)


def run_evaluate(args: argparse.Namespace) -> int:
    """Handler of ``gshoi evaluate``."""
    from gshoi.eval.dataset import evaluate_dataset, markdown_table, phase_table
    from gshoi.eval.metrics import MetricConfig
    from gshoi.versions import installed_versions

    tracks = [t.strip() for t in args.tracks.split(",") if t.strip()]
    for name, v, lo in (
        ("--views", args.views, 1),
        ("--size", args.size, 16),
        ("--frames", args.frames, 1),
        ("--iv-frames", args.iv_frames, 1),
        ("--hand-gaussians", args.hand_gaussians, 100),
    ):
        if v < lo:
            raise GshoiError(f"{name} must be at least {lo}, got {v}")
    if args.sim_frames not in ("last", "all"):
        try:
            int(args.sim_frames)
        except ValueError:
            raise GshoiError(
                f"--sim-frames must be 'last', 'all' or a frame index, got {args.sim_frames!r}"
            ) from None
    cfg = MetricConfig(
        views=args.views,
        size=args.size,
        render_frames=args.frames,
        iv_frames=args.iv_frames,
        iv_pitch_mm=args.iv_pitch_mm,
        contact_mm=args.contact_mm,
    )
    sim_fn = None
    if args.sim:
        from gshoi.errors import require

        require("mujoco", "sim")
        from sim.evaluate import track_sim_metrics

        sim_fn = track_sim_metrics
    sequences = None
    if args.every != 1:
        from gshoi.data.dataset import Dataset

        sequences = Dataset.open(args.data).sequences(args.split, every=args.every)
    t0 = time.perf_counter()
    report = evaluate_dataset(
        args.data,
        args.split,
        tracks,
        sequences=sequences,
        sim_fn=sim_fn,
        sim_frames=args.sim_frames,
        render=not args.no_render,
        config=cfg,
        hand_gaussians=args.hand_gaussians,
        workers=args.workers,
        progress=not args.quiet,
    )
    report = {
        "command": " ".join(["gshoi", *sys.argv[1:]])
        if sys.argv[0].endswith("gshoi")
        else " ".join(sys.argv),
        "argv": sys.argv,
        "versions": installed_versions(),
        "time_s": time.perf_counter() - t0,
        **report,
    }
    from gshoi.io import atomic_write

    out = atomic_write(args.out, json.dumps(report, indent=2))
    table = markdown_table(report)
    phases = phase_table(report)  # only when the GT tracks label phases (format version 2)
    table += f"\n{phases}" if phases else ""
    md = out.with_name(out.stem + ".md")
    atomic_write(md, f"# gshoi evaluate: {args.data} ({args.split})\n\n`{report['command']}`\n\n{table}")
    sys.stdout.write(table)
    log.info("wrote %s and %s", out, md)
    return 0


def register(subparsers) -> None:
    """Add ``gshoi evaluate`` to the main CLI's subparsers."""
    p = subparsers.add_parser("evaluate", help="score method tracks on a dataset split (JSON + markdown)")
    p.add_argument("--data", required=True, help="dataset directory")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument(
        "--tracks", default="gt,noisy", help="comma-separated track names (sequences/<sid>/<name>.npz)"
    )
    p.add_argument("--out", required=True, help="report JSON path (report.md is written beside it)")
    p.add_argument("--sim", action="store_true", help="add MuJoCo metrics (sim_disp_mm, success_6dir)")
    p.add_argument("--sim-frames", default="last", help="frames for --sim: last (default), all or an index")
    p.add_argument("--workers", type=int, default=1, help="parallel processes over sequences")
    p.add_argument("--views", type=int, default=4, help="render views around the object (psnr/ssim)")
    p.add_argument("--size", type=int, default=128, help="render size in pixels")
    p.add_argument("--frames", type=int, default=2, help="rendered frames per sequence (evenly spaced)")
    p.add_argument("--no-render", action="store_true", help="skip psnr/ssim")
    p.add_argument("--iv-frames", type=int, default=4, help="frames averaged for iv_cm3")
    p.add_argument("--iv-pitch-mm", type=float, default=2.0, help="voxel pitch of iv_cm3 (mm)")
    p.add_argument("--contact-mm", type=float, default=4.0, help="contact threshold tau (mm)")
    p.add_argument("--hand-gaussians", type=int, default=4000, help="hand surfels posed for PD/contact")
    p.add_argument(
        "--every", type=int, default=1, help="every K-th sequence of the split, in id order (as the benches)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_evaluate)
