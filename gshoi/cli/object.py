"""``gshoi object fit``: object Gaussians of a basic shape, a procedural instance or a mesh file.

Argument parsing and output only; the fit is :func:`gshoi.gaussians.object_fit.fit_object_gaussians`.
"""

from __future__ import annotations

import argparse
import json
import logging

from gshoi.errors import GshoiError

__all__ = ["register"]

log = logging.getLogger(__name__)


def _cmd_object_fit(args: argparse.Namespace) -> int:
    from gshoi.data.object_spec import load_object_mesh
    from gshoi.gaussians.object_fit import fit_object_gaussians, preview_image
    from gshoi.gaussians.ply import write_ply
    from gshoi.render.preview import save_png

    if args.gaussians < 1 or args.views < 1 or args.iters < 0 or args.size < 4:
        raise GshoiError("--gaussians and --views must be ≥ 1, --iters ≥ 0 and --size ≥ 4")
    mesh = load_object_mesh(args.mesh, repair=args.repair)
    g, stats = fit_object_gaussians(
        mesh,
        num_gaussians=args.gaussians,
        views=args.views,
        iters=args.iters,
        image_size=args.size,
        seed=args.seed,
        progress=not args.quiet,
        threads=args.threads or None,
    )
    write_ply(g, args.out)
    stats = {"mesh": args.mesh, "out": str(args.out), **stats}
    if args.preview:
        save_png(preview_image(mesh, g), args.preview)
        stats["preview"] = str(args.preview)
    print(json.dumps(stats, indent=None if args.quiet else 1))
    return 0


def register(subparsers) -> None:
    """Add ``gshoi object fit`` to the main CLI's subparsers."""
    from gshoi.data.object_spec import SPEC_HELP, add_repair_option

    obj = subparsers.add_parser("object", help="object Gaussians")
    osub = obj.add_subparsers(dest="object_cmd", required=True)
    p = osub.add_parser("fit", help="fit 2D Gaussian surfels to multi-view renders of a mesh")
    p.add_argument("mesh", help=f"the object: {SPEC_HELP} (obj/ply/stl/glb/off, metres)")
    add_repair_option(p)
    p.add_argument("--out", required=True, help="output PLY (2DGS layout)")
    p.add_argument("--gaussians", type=int, default=5000, help="number of surfels (fixed budget)")
    p.add_argument("--views", type=int, default=48, help="training views on a sphere around the object")
    p.add_argument("--iters", type=int, default=300, help="optimisation steps (2 views each)")
    p.add_argument("--size", type=int, default=96, help="training image size in pixels")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preview", default=None, help="PNG of the mesh beside the fitted Gaussians")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: robust on shared cores; 0: torch's)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar; one-line JSON")
    p.set_defaults(func=_cmd_object_fit)
