"""``gshoi demo``: denoise the bundled noisy grasp; before/after PNG, metrics, JSON."""

from __future__ import annotations

import argparse

from gshoi.cli.denoise import add_denoiser_args


def _cmd_demo(args: argparse.Namespace) -> int:
    """The README's main job: denoise the bundled sequence, render before/after, report metrics."""
    from gshoi.cli.denoise import make_denoiser
    from gshoi.eval.demo import run_demo

    report = run_demo(
        args.out, denoiser=make_denoiser(args), size=args.size, views=args.views, seed=args.seed
    )
    from gshoi.eval.demo import markdown

    print(markdown(report["metrics"]))
    t = report["timings_s"]
    print(f"\ndenoised {report['demo'].get('sequence', 'the demo sequence')} in {t['total_s']:.1f} s "
          f"(demo total {t['demo_total_s']:.1f} s); wrote {report['files']['png']}, metrics.md and "
          f"report.json to {args.out}/")  # fmt: skip
    return 0


def register(sub) -> None:
    demo = sub.add_parser("demo", help="denoise the bundled noisy grasp; before/after PNG, metrics, JSON")
    demo.add_argument("--out", default="out/demo", help="output directory")
    demo.add_argument("--size", type=int, default=192, help="render size in pixels")
    demo.add_argument("--views", type=int, default=3, help="views per row of before_after.png")
    add_denoiser_args(demo)
    demo.set_defaults(func=_cmd_demo)
