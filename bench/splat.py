"""Benchmark of the 2DGS renderers; prints ONE JSON object.

Fast depth renderer (gshoi.render.fast_depth) on 5,250 J2GS-like cameras (8×8, 16×16, 32×32)
against a 20k-surfel mug, its speed-up over the reference rasteriser (timed on a subset of the
cameras and scaled), the first (JIT) call, a breakdown of where the time goes, reference RGB
renders of 30k surfels at 256² and 512², and an object fit of 5k surfels.

    .venv/bin/python bench/splat.py [--cameras 5250] [--ref-cameras 64] [--skip-fit] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gshoi.geometry import look_at
from gshoi.versions import with_versions


def _mesh(seed: int):
    """The mug-like test object (gshoi.data.shapes), or a trimesh sphere if that is unavailable."""
    try:
        from gshoi.data.shapes import make_shape

        return make_shape("mug", seed=seed), "mug (gshoi.data.shapes)"
    except Exception as exc:  # pragma: no cover - depends on another module
        import trimesh

        return trimesh.creation.icosphere(subdivisions=5, radius=0.04), f"sphere r=40mm ({exc})"


def make_object(mesh, n: int, *, inside_frac: float, seed: int) -> dict[str, torch.Tensor]:
    """n surfels: tangent to the surface, (inside_frac of them) scattered 0.5–3 mm inside."""
    import trimesh

    from gshoi.geometry import matrix_to_quaternion

    rng = np.random.default_rng(seed)
    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=seed)
    nrm = mesh.face_normals[fid]
    spacing = math.sqrt(mesh.area / n)
    n_in = int(inside_frac * n)
    depth = np.zeros(n)
    depth[:n_in] = rng.uniform(0.5e-3, 3e-3, n_in)
    pts = pts - nrm * depth[:, None]
    # Random tangent frame around each normal.
    a = rng.normal(size=(n, 3))
    tu = a - (a * nrm).sum(1, keepdims=True) * nrm
    tu /= np.linalg.norm(tu, axis=1, keepdims=True)
    tv = np.cross(nrm, tu)
    rot = np.stack([tu, tv, nrm], axis=-1)  # columns
    quats = matrix_to_quaternion(torch.from_numpy(rot)).float()
    scales = spacing * rng.uniform(0.4, 0.9, size=(n, 2))
    opac = rng.uniform(0.5, 0.99, size=n)
    return {
        "means": torch.from_numpy(pts).float(),
        "quats": quats,
        "scales": torch.from_numpy(scales).float(),
        "opacities": torch.from_numpy(opac).float(),
        "spacing_mm": spacing * 1e3,
    }


def make_cameras(obj, C: int, size: int, *, seed: int):
    """J2GS-like cameras: 5–30 mm outside the surface near a random surfel, looking at it, FoV 2–5°."""
    from gshoi.render.camera import Cameras

    g = np.random.default_rng(seed + 1)
    means = obj["means"].double().numpy()
    from gshoi.geometry import quaternion_to_matrix

    nrm = quaternion_to_matrix(obj["quats"].double())[:, :, 2].numpy()
    anchor = g.integers(0, len(means), C)
    tgt = means[anchor]
    n = nrm[anchor]
    lat = g.normal(size=(C, 3)) * 0.01
    lat -= (lat * n).sum(1, keepdims=True) * n
    eye = tgt + n * g.uniform(0.005, 0.030, (C, 1)) + lat
    vm = look_at(torch.from_numpy(eye), torch.from_numpy(tgt)).float()
    fov = g.uniform(2.0, 5.0, C)
    f = 0.5 * size / np.tan(np.radians(fov) / 2.0)
    K = torch.zeros(C, 3, 3)
    K[:, 0, 0] = torch.from_numpy(f).float()
    K[:, 1, 1] = K[:, 0, 0]
    K[:, 0, 2] = K[:, 1, 2] = 0.5 * size
    K[:, 2, 2] = 1.0
    return Cameras(vm, K, size, size, torch.full((C,), 1e-3), torch.full((C,), 10.0))


def _time(fn, repeat: int = 3) -> tuple[float, float]:
    """Best (wall, process CPU) seconds over ``repeat`` calls."""
    wall = cpu = math.inf
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = min(wall, time.perf_counter() - w), min(cpu, time.process_time() - c)
    return wall, cpu


def bench_fast(obj, C: int, size: int, ref_cameras: int, repeat: int, seed: int) -> dict:
    """Fast renderer on C cameras at size² px: time, stage breakdown, counts, reference speed-up."""
    from gshoi.render import fast_depth as fd
    from gshoi.render.reference import rasterize

    cams = make_cameras(obj, C, size, seed=seed)
    args = (obj["means"], obj["quats"], obj["scales"], obj["opacities"], cams)
    out = fd.render_depth(*args)  # warm (JIT/cache load happened in the caller)
    wall, cpu = _time(lambda: fd.render_depth(*args), repeat)
    (_, _, al), st = fd._render_numba(*args, cull=True)
    lim = st[:, 0].copy()
    stage = {}
    for k, name in ((1, "gather"), (2, "gather_sort")):
        stage[name] = _time(lambda k=k: fd._render_numba(*args, cull=True, stage=k, slab_limits=lim), repeat)
    P = size * size
    res = {
        "s": wall,
        "cpu_s": cpu,
        "per_camera_us": wall / C * 1e6,
        "breakdown_wall_s": {
            "grid_index_build_once": None,
            "cull_gather": stage["gather"][0],
            "sort": max(0.0, stage["gather_sort"][0] - stage["gather"][0]),
            "composite": max(0.0, wall - stage["gather_sort"][0]),
        },
        "per_camera": {
            "depth_slabs": float(st[:, 0].mean()),
            "candidates": float(st[:, 1].mean()),
            "composited_surfels": float(st[:, 2].mean()),
            "cells_scanned": float(st[:, 5].mean()),
            "surfels_tested": float(st[:, 6].mean()),
        },
        "pixel_evaluations_per_pixel": float(st[:, 3].mean() / P),
        "opaque_pixel_fraction": float((out.alpha > 0.5).float().mean()),
        "finished_pixel_fraction": float((al > 1 - 1e-4).mean()),
    }
    # Reference rasteriser on a subset of the same cameras, scaled to all of them.
    sub = cams[torch.arange(min(ref_cameras, C))]
    colors = torch.ones(len(obj["means"]), 3)
    ref_args = (obj["means"], obj["quats"], obj["scales"], obj["opacities"], colors, sub)
    t_ref, _ = _time(lambda: rasterize(*ref_args), 1)
    ref = rasterize(*ref_args)
    fast_sub = fd.render_depth(*args[:4], sub)
    m = ref.alpha > 0.5
    res["reference"] = {
        "cameras_timed": len(sub),
        "s_on_subset": t_ref,
        "s_scaled_to_all": t_ref * C / len(sub),
        "note": f"reference rasterize timed on the first {len(sub)} cameras and scaled linearly to {C}",
    }
    res["speedup_vs_reference"] = t_ref * C / len(sub) / wall
    res["agreement_on_subset"] = {
        "alpha_max_abs": float((fast_sub.alpha - ref.alpha).abs().max()),
        "depth_expected_max_abs_mm_where_alpha_gt_0.5": float(
            (fast_sub.depth_expected - ref.depth_expected)[m].abs().max() * 1e3
        ) if bool(m.any()) else None,
        "depth_median_max_abs_mm_where_alpha_gt_0.5": float(
            (fast_sub.depth_median - ref.depth_median)[m].abs().max() * 1e3
        ) if bool(m.any()) else None,
    }  # fmt: skip
    return res


def bench_torch_backend(obj, C: int, size: int, sub: int, seed: int) -> dict:
    """The batched torch backend on the CPU (its real target is CUDA), on a subset, scaled."""
    from gshoi.render import fast_depth as fd

    cams = make_cameras(obj, C, size, seed=seed)[torch.arange(sub)]
    args = (obj["means"], obj["quats"], obj["scales"], obj["opacities"], cams)
    t, _ = _time(lambda: fd.render_depth(*args, backend="torch"), 1)
    return {"cameras_timed": sub, "s_on_subset": t, "s_scaled_to_all": t * C / sub}


def bench_rgb(mesh, size: int, seed: int) -> dict:
    """Reference RGB render of 30k surfels, one camera, size² px."""
    try:
        from gshoi.render.camera import Cameras
        from gshoi.render.reference import rasterize
    except ImportError as exc:
        return {"s": None, "reason": f"gshoi.render.reference not importable: {exc}"}
    obj = make_object(mesh, 30000, inside_frac=0.1, seed=seed)
    centre = torch.from_numpy(np.asarray(mesh.bounds.mean(0))).float()
    eye = centre + torch.tensor([0.2, -0.15, 0.12])
    cams = Cameras.look_at(
        eye[None], centre[None], fov_deg=40.0, width=size, height=size, near=0.01, far=10.0
    )
    colors = torch.rand(30000, 3, generator=torch.Generator().manual_seed(seed))
    args = (obj["means"], obj["quats"], obj["scales"], obj["opacities"], colors, cams)
    t, cpu = _time(lambda: rasterize(*args), 2)
    out = rasterize(*args)
    return {"s": t, "cpu_s": cpu, "covered_fraction": float((out.alpha > 0.5).float().mean())}


def bench_fit(mesh, seed: int) -> dict:
    """Object fit of 5k surfels with the defaults of gshoi.gaussians.object_fit."""
    try:
        from gshoi.gaussians.object_fit import fit_object_gaussians
    except ImportError as exc:
        return {"s": None, "reason": f"gshoi.gaussians.object_fit not importable: {exc}"}
    t = time.perf_counter()
    g, stats = fit_object_gaussians(mesh, num_gaussians=5000, seed=seed, progress=False)
    return {"s": time.perf_counter() - t, "gaussians": g, "stats": stats}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cameras", type=int, default=5250)
    ap.add_argument("--surfels", type=int, default=20000)
    ap.add_argument("--ref-cameras", type=int, default=64, help="cameras the reference is timed on")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sizes", default="8,16,32")
    ap.add_argument("--skip-fit", action="store_true", help="leave object_fit_5k_s null (it takes minutes)")
    ap.add_argument("--skip-rgb", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import numba

    from gshoi.render import fast_depth as fd

    mesh, mesh_name = _mesh(args.seed)
    obj = make_object(mesh, args.surfels, inside_frac=0.1, seed=args.seed)
    result: dict = {
        "bench": "splat",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "numba_threading_layer": None,
        "torch_threads": torch.get_num_threads(),
        "load_average_at_start": os.getloadavg()[0],
        "object": {
            "mesh": mesh_name,
            "surfels": args.surfels,
            "inside_fraction": 0.1,
            "spacing_mm": obj["spacing_mm"],
            "opacity_range": [0.5, 0.99],
            "scale_range_x_spacing": [0.4, 0.9],
        },
        "cameras": {
            "count": args.cameras,
            "placement": "5–30 mm outside the surface near a random surfel (±10 mm lateral), looking at it",
            "fov_deg": [2.0, 5.0],
            "near_m": 1e-3,
            "far_m": 10.0,
        },
    }
    # First call: JIT compile, or loading numba's on-disk cache if this machine compiled before.
    cams = make_cameras(obj, 16, 8, seed=args.seed)
    t0 = time.perf_counter()
    fd.render_depth(obj["means"], obj["quats"], obj["scales"], obj["opacities"], cams)
    result["first_call_s"] = time.perf_counter() - t0
    result["first_call_note"] = (
        "numba compile on a cold cache (~25 s measured here), or load of the cached machine code "
        "(__pycache__) on later runs; includes building the spatial index"
    )
    try:
        result["numba_threading_layer"] = numba.threading_layer()
    except ValueError:
        pass
    from gshoi.render.culling import build_grid

    t_grid, _ = _time(
        lambda: build_grid(*(obj[k].double().numpy() for k in ("means", "quats", "scales", "opacities"))), 3
    )
    result["grid_index_build_s"] = t_grid
    result["grid_index_note"] = "built once per object and cached across calls with equal surfel values"

    for size in (int(s) for s in args.sizes.split(",")):
        r = bench_fast(obj, args.cameras, size, args.ref_cameras, args.repeat, args.seed)
        r["breakdown_wall_s"]["grid_index_build_once"] = t_grid
        result[f"fast_depth_{size}x{size}"] = r
        result[f"fast_depth_{size}x{size}_s"] = r["s"]
    result["torch_backend_cpu_16x16"] = bench_torch_backend(obj, args.cameras, 16, 128, args.seed)
    result["target_16x16_s"] = 0.15
    result["target_16x16_met"] = result.get("fast_depth_16x16_s", math.inf) <= 0.15

    if args.skip_rgb:
        result["rgb_256_30k_s"] = result["rgb_512_30k_s"] = None
    else:
        for size in (256, 512):
            r = bench_rgb(mesh, size, args.seed)
            result[f"rgb_{size}_30k_s"] = r.pop("s")
            result[f"rgb_{size}_30k"] = r
    if args.skip_fit:
        result["object_fit_5k_s"] = None
        result["object_fit_5k"] = {"reason": "skipped (--skip-fit)"}
    else:
        r = bench_fit(mesh, args.seed)
        result["object_fit_5k_s"] = r["s"]
        g = r.get("gaussians")
        if g is not None:
            st = r["stats"]
            result["object_fit_5k"] = {
                "count": st.get("count"),
                "psnr_db": st.get("psnr_db"),
                "centre_sdf_mm": st.get("centre_sdf_mm"),
            }
            # The fast renderer on a real fit (5k surfels), 16×16, same camera recipe.
            fobj = {"means": g.means, "quats": g.quats, "scales": g.scales, "opacities": g.opacities}
            fr = bench_fast(fobj, args.cameras, 16, args.ref_cameras, args.repeat, args.seed)
            result["fast_depth_16x16_on_fitted_5k_s"] = fr["s"]
            result["fast_depth_16x16_on_fitted_5k"] = {
                k: fr[k] for k in ("per_camera", "pixel_evaluations_per_pixel", "opaque_pixel_fraction",
                                   "speedup_vs_reference", "agreement_on_subset")
            }  # fmt: skip
        else:
            result["object_fit_5k"] = {"reason": r.get("reason")}
    print(json.dumps(with_versions(result), indent=1, default=float))


if __name__ == "__main__":
    main()
