"""``gshoi object fit``: object Gaussians of a basic shape, a procedural instance or a mesh file."""

from __future__ import annotations

import argparse
import json
import logging
import math

import numpy as np
import torch

from gshoi.errors import GshoiError

__all__ = ["preview_image", "register"]

log = logging.getLogger(__name__)


def preview_image(
    mesh,
    gaussians,
    *,
    size: int = 320,
    azimuth_deg: float = 35.0,
    elevation_deg: float = 25.0,
    background: tuple[float, float, float] = (0.55, 0.6, 0.68),
):
    """[H, 4W, 3] uint8: shaded mesh, mesh albedo, fitted Gaussians and their normals, one view.

    The mesh goes through :func:`gshoi.render.preview.render_mesh`; the Gaussians through the
    reference rasteriser with the same camera (extrinsics and intrinsics of
    :func:`gshoi.render.preview.camera`).
    """
    from gshoi.gaussians.object_fit import render_mesh_views
    from gshoi.render.camera import Cameras
    from gshoi.render.preview import camera, grid, render_mesh
    from gshoi.render.reference import rasterize_gaussians

    V = np.asarray(mesh.vertices, dtype=np.float64)
    centre = 0.5 * (V.min(0) + V.max(0))
    radius = float(np.linalg.norm(V - centre, axis=1).max())
    fov = 40.0
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    eye = centre + radius / math.sin(math.radians(fov) / 2) * 1.1 * np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )
    corner = None
    try:
        corner = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
    except Exception:  # meshes without vertex colours render in the default tone
        pass
    shaded = render_mesh(
        mesh.vertices,
        mesh.faces,
        eye=eye,
        target=centre,
        fov_deg=fov,
        width=size,
        height=size,
        colors=corner,
        background=background,
    )
    R, t, K = camera(eye, centre, (0, 0, 1), fov, size, size)
    vm = np.eye(4)
    vm[:3, :3], vm[:3, 3] = R, t
    cams = Cameras(
        torch.tensor(vm, dtype=torch.float32), torch.tensor(K, dtype=torch.float32), size, size, 1e-3, 10.0
    )
    gt = render_mesh_views(mesh, cams, supersample=2)
    bg = torch.tensor(background, dtype=torch.float32)
    albedo = gt["rgb"][0] + (1.0 - gt["alpha"][0, ..., None]) * bg
    g = gaussians.to(dtype=torch.float32)
    out = rasterize_gaussians(g, cams, background=bg)
    nrm = out.normals[0] / out.alpha[0, ..., None].clamp_min(1e-6)
    light = torch.nn.functional.normalize(
        torch.tensor(centre - eye, dtype=torch.float32) - 0.35 * cams.viewmats[0, 1, :3], dim=0
    )
    shade = (0.35 + 0.65 * (nrm @ -light).abs())[..., None] * torch.tensor([0.9, 0.9, 0.9])
    shade = shade * out.alpha[0, ..., None] + (1.0 - out.alpha[0, ..., None]) * bg
    to8 = lambda x: np.round(np.clip(x.detach().cpu().numpy(), 0, 1) * 255).astype(np.uint8)  # noqa: E731
    shade_rgb = to8(shade)
    panels = [shaded, to8(albedo), to8(out.rgb[0]), shade_rgb]
    captions = [
        "mesh (shaded)",
        "mesh albedo (target)",
        f"2DGS fit ({g.num} surfels)",
        "2DGS normals (shaded)",
    ]
    return grid(panels, cols=4, captions=captions)


def _cmd_object_fit(args: argparse.Namespace) -> int:
    from gshoi.data.object_spec import load_object_mesh
    from gshoi.gaussians.object_fit import fit_object_gaussians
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
