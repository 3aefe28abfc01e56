"""Object fits with 2DGS's depth-distortion term: what they cost the fit and buy the depth renderer.

Issue 17 asks for fewer, more opaque layers from the object fit itself. This bench fits each
object once per regulariser setting (``FitConfig.distortion_weight``, ``opacity_weight``; the
first setting, all zero by default, is the fit as before),
with the full preset's fit settings, and reports per weight

* the fit: held-out PSNR, alpha MAE, expected-depth error against the mesh, centre signed
  distance, mean opacity, fit time;
* the fast depth renderer (``gshoi.render.fast_depth``) on 5,250 bench cameras at 8×8
  (bench/splat.py's recipe) and, for the demo bottle, on the real J2GS layout of the demo
  window: time (interleaved over the weights, best of ``--repeat``, so the ratios hold on a
  shared machine), surfels composited per camera, pixel evaluations per pixel;
* how true the rendered depth is there: |expected depth − the mesh's z-buffer depth| (mm) on
  pixels that the mesh covers fully and the render has alpha > 0.5 (a subset of cameras).

    .venv/bin/python bench/splat_distortion.py [--objects demo,mug-0001,box-0004,bowl-0000]
        [--configs "d=0,d=100,o=0.05,o=0.2,d=100;o=0.2"] [--cameras 5250] [--repeat 3] [--out FILE]

Prints ONE JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.append(str(Path(__file__).resolve().parent))  # bench/splat.py's camera recipe

from gshoi.versions import with_versions

DEMO = Path(__file__).resolve().parents[1] / "gshoi" / "assets" / "demo"


def load_mesh(name: str):
    """``demo`` (the shipped demo bottle's mesh) or an object spec (docs/objects.md)."""
    import trimesh

    from gshoi.data.object_spec import load_object_mesh

    if name == "demo":
        return trimesh.load(DEMO / "mesh.obj", force="mesh", process=False)
    return load_object_mesh(name)


def depth_truth(g, mesh, cams, every: int) -> dict:
    """Expected depth of the fast renderer against the mesh z-buffer on every ``every``-th camera."""
    from gshoi.gaussians.object_fit import render_mesh_views
    from gshoi.render import fast_depth as fd

    sub = cams[torch.arange(0, len(cams), every)]
    out = fd.render_depth(g.means, g.quats, g.scales, g.opacities, sub)
    gt = render_mesh_views(mesh, sub, supersample=2)
    m = (gt["alpha"] > 0.999) & (out.alpha > 0.5)
    err = (out.depth_expected - gt["depth"])[m].abs() * 1e3
    cov = gt["alpha"] > 0.999
    if not bool(m.any()):
        return {"cameras": len(sub), "pixels": 0}
    return {
        "cameras": len(sub),
        "pixels": int(m.sum()),
        "abs_err_mm_median": float(err.median()),
        "abs_err_mm_p90": float(err.quantile(0.9)),
        "abs_err_mm_mean": float(err.mean()),
        "covered_pixels_with_alpha_gt_0.5": float(m.sum() / cov.sum().clamp_min(1)),
    }


def render_stats(g, cams) -> dict:
    from gshoi.render import fast_depth as fd

    _, st = fd._render_numba(g.means, g.quats, g.scales, g.opacities, cams, cull=True, depth_tol=fd.DEPTH_TOL)
    P = int(cams.width) * int(cams.height)
    return {
        "composited_per_camera": float(st[:, 2].mean()),
        "candidates_per_camera": float(st[:, 1].mean()),
        "pixel_evaluations_per_pixel": float(st[:, 3].mean() / P),
    }


def fit_config(spec: str):
    """``d=100;o=0.2`` → FitConfig(distortion_weight=100, opacity_weight=0.2)."""
    from gshoi.gaussians.object_fit import FitConfig

    names = {"d": "distortion_weight", "o": "opacity_weight"}
    kw = {}
    for part in filter(None, spec.split(";")):
        k, _, v = part.partition("=")
        if k not in names:
            raise SystemExit(f"--configs: unknown key {k!r} in {spec!r} (d=…, o=…)")
        kw[names[k]] = float(v)
    return FitConfig(**kw)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", default="demo,mug-0001,box-0004,bowl-0000")
    ap.add_argument(
        "--configs",
        default="d=0,d=100,o=0.05,o=0.2,d=100;o=0.2",
        help="fit regulariser settings, comma-separated: d=distortion_weight;o=opacity_weight "
        "(the first is the baseline)",
    )
    ap.add_argument("--cameras", type=int, default=5250)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--truth-every", type=int, default=10, help="depth against the mesh on every k-th camera")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from splat import j2gs_cameras, make_cameras

    from gshoi.data.presets import PRESETS
    from gshoi.gaussians.object_fit import fit_object_gaussians
    from gshoi.render import fast_depth as fd

    fit_kw = dict(PRESETS["full"]["fit"])
    weights = args.configs.split(",")
    result: dict = {
        "bench": "splat_distortion",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "load_average_at_start": os.getloadavg()[0],
        "fit_settings": fit_kw,
        "depth_tol_m": fd.DEPTH_TOL,
        "objects": {},
    }
    for name in args.objects.split(","):
        mesh = load_mesh(name)
        rows, cams = {}, {}
        for w in weights:
            t0 = time.perf_counter()
            g, st = fit_object_gaussians(mesh, **fit_kw, seed=args.seed, progress=False, config=fit_config(w))
            fit_s = time.perf_counter() - t0
            obj = {"means": g.means, "quats": g.quats, "scales": g.scales, "opacities": g.opacities}
            layouts = {"bench_8x8": make_cameras(obj, args.cameras, 8, seed=args.seed)}
            if name == "demo":
                layouts["j2gs_demo_window"] = j2gs_cameras(gaussians=g)[1]
            fd.render_depth(g.means, g.quats, g.scales, g.opacities, layouts["bench_8x8"][torch.arange(4)])
            rows[w] = {
                "fit": {
                    "s": fit_s,
                    "heldout_psnr_db": st["psnr_db"],
                    "heldout_alpha_mae": st["heldout"].get("alpha_mae"),
                    "heldout_depth_err_mm_median": st["depth_err_mm_median"],
                    "centre_sdf_mm": st["centre_sdf_mm"],
                    "opacity_mean": st["opacity_mean"],
                },
                "layouts": {
                    k: {**render_stats(g, c), "depth_vs_mesh": depth_truth(g, mesh, c, args.truth_every)}
                    for k, c in layouts.items()
                },
            }
            cams[w] = (g, layouts)
        # Time every weight's fit on its cameras, interleaved.
        best = {(w, k): math.inf for w in weights for k in cams[w][1]}
        for _ in range(args.repeat):
            for w in weights:
                g, layouts = cams[w]
                for k, c in layouts.items():
                    t = time.perf_counter()
                    fd.render_depth(g.means, g.quats, g.scales, g.opacities, c)
                    best[(w, k)] = min(best[(w, k)], time.perf_counter() - t)
        for (w, k), t in best.items():
            rows[w]["layouts"][k]["s"] = t
            rows[w]["layouts"][k]["time_vs_first_config"] = t / best[(weights[0], k)]
        result["objects"][name] = {str(w): r for w, r in rows.items()}
        print(f"{name}: done", file=sys.stderr)
    result["load_average_at_end"] = os.getloadavg()
    text = json.dumps(with_versions(result), indent=1, default=float)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
