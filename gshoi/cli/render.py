"""``gshoi render``: a PNG of the posed hand Gaussians with an object's Gaussians at one frame.

Argument parsing and output only; the picture comes from :func:`gshoi.render.scene.render_track_frame`.
"""

from __future__ import annotations

import argparse
import json
import time

from gshoi.errors import GshoiError


def _parse_rgb(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(0.0 <= v <= 1.0 for v in vals):
        raise GshoiError(f"--background must be three numbers in [0, 1] like 1,1,1; got {text!r}")
    return vals  # type: ignore[return-value]


def _cmd_render(args: argparse.Namespace) -> int:
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.ply import read_ply
    from gshoi.render.preview import save_png
    from gshoi.render.scene import parse_view, render_track_frame

    t0 = time.perf_counter()
    view = parse_view(args.view)
    view.fov_deg = float(args.fov)
    if not 0 < view.fov_deg < 170:
        raise GshoiError(f"--fov must be in (0, 170) degrees, got {args.fov}")
    if not 8 <= args.size <= 4096:
        raise GshoiError(f"--size must be between 8 and 4096 pixels, got {args.size}")
    bg = _parse_rgb(args.background)
    obj = read_ply(args.object, quat_order=args.quat_order)
    track = PoseTrack.load(args.track)
    frame = len(track) - 1 if args.frame is None else args.frame
    if not -len(track) <= frame < len(track):
        raise GshoiError(f"--frame {args.frame} is out of range: {args.track} has {len(track)} frames")
    img, info = render_track_frame(
        obj, track, frame, view=view, size=args.size, model=args.model,
        hand_gaussians=args.hand_gaussians, seed=args.seed, background=bg,
    )  # fmt: skip
    path = save_png(img, args.out)
    print(
        json.dumps(
            {"out": str(path), **info, "size": args.size, "seconds": round(time.perf_counter() - t0, 2)}
        )
    )
    return 0


def register(subparsers) -> None:
    """Add ``gshoi render`` to the main CLI's subparsers."""
    p = subparsers.add_parser("render", help="render posed hand Gaussians with an object's Gaussians to PNG")
    p.add_argument("--object", required=True, help="object Gaussians (3DGS/2DGS/gsplat .ply)")
    p.add_argument("--track", required=True, help="pose track .npz (object frame)")
    p.add_argument("--frame", type=int, default=None, help="frame index (default: the last)")
    p.add_argument("--view", default="30,20", help="azimuth,elevation in degrees about the object centre")
    p.add_argument("--size", type=int, default=512, help="image width and height in pixels")
    p.add_argument("--fov", type=float, default=40.0, help="horizontal field of view (degrees)")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--background", default="1,1,1", help="background RGB in [0, 1]")
    p.add_argument("--hand-gaussians", type=int, default=8000, help="number of hand surfels")
    p.add_argument("--seed", type=int, default=0, help="seed of the hand surfels' sampling")
    p.add_argument("--model", default=None, help="hand model (default: the track's; 'openhand')")
    p.add_argument("--quat-order", choices=("wxyz", "xyzw"), default="wxyz", help="rot_0..3 order in the PLY")
    p.set_defaults(func=_cmd_render)
