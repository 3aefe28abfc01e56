"""Benchmark of the 2DGS renderers; prints ONE JSON object (and writes it to --out).

Fast depth renderer (gshoi.render.fast_depth) on 5,250 J2GS-like cameras (8×8, 16×16) against
a 20k-surfel mug and against fitted objects (the shipped demo fit, and with --fit a 5k-surfel
fit of the mug): the default early stop, the same kernel with depth_tol=0, and the kernel
before issue 17 (bench/_old_render.py, loaded from git) timed interleaved in one process, so
the ratios hold on a shared machine; the speed-up over the reference rasteriser (timed on a
subset of the cameras and scaled), agreement figures, the first (JIT) call, a breakdown of
where the time goes, and optionally reference RGB renders of 30k surfels at 256² and 512².

Also the real J2GS layout (--no-j2gs skips it): the demo window's 10 frames × 21 joints × 25
anchors on the demo Gaussians, with how many candidates the cameras looking at one anchor share.

    .venv/bin/python bench/splat.py [--cameras 5250] [--ref-cameras 64] [--sizes 8,16] [--no-old]
                                    [--no-j2gs] [--fit] [--rgb] [--out FILE]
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
sys.path.append(str(Path(__file__).resolve().parent))  # bench/_old_render.py (last: bench/sim.py ≠ sim/)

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


def _agreement(got, want, mask) -> dict:
    """Max differences of two depth renders; depths only where ``mask`` (alpha > 0.5)."""
    any_ = bool(mask.any())
    return {
        "alpha_max_abs": float((got.alpha - want.alpha).abs().max()),
        "depth_expected_max_abs_mm_where_alpha_gt_0.5": float(
            (got.depth_expected - want.depth_expected)[mask].abs().max() * 1e3
        ) if any_ else None,
        "depth_median_max_abs_mm_where_alpha_gt_0.5": float(
            (got.depth_median - want.depth_median)[mask].abs().max() * 1e3
        ) if any_ else None,
    }  # fmt: skip


def bench_fast(obj, C: int, size: int, ref_cameras: int, repeat: int, seed: int, old=None, cams=None) -> dict:
    """Fast renderer on C cameras at size² px (``cams``, or :func:`make_cameras`'s): time
    (stopped, unstopped, old kernel), stage breakdown, counts, reference speed-up and agreement."""
    from gshoi.render import fast_depth as fd
    from gshoi.render.reference import rasterize

    cams = make_cameras(obj, C, size, seed=seed) if cams is None else cams
    args = (obj["means"], obj["quats"], obj["scales"], obj["opacities"], cams)
    out = fd.render_depth(*args)  # warm (JIT/cache load happened in the caller)
    full = fd.render_depth(*args, depth_tol=0.0)
    variants = {
        "stopped": lambda: fd.render_depth(*args),
        "unstopped": lambda: fd.render_depth(*args, depth_tol=0.0),
    }
    if old is not None:
        old.render_depth(*args)  # warm
        variants["old_kernel"] = lambda: old.render_depth(*args)
    times = {k: (math.inf, math.inf) for k in variants}
    for _ in range(repeat):  # interleaved, so that load changes hit every variant alike
        for k, fn in variants.items():
            w, c = _time(fn, 1)
            times[k] = (min(times[k][0], w), min(times[k][1], c))
    wall, cpu = times["stopped"]
    _, st = fd._render_numba(*args, cull=True, depth_tol=fd.DEPTH_TOL)
    lim = st[:, 0].copy()
    stage = {}
    for k, name in ((1, "gather"), (2, "gather_sort")):
        stage[name] = _time(
            lambda k=k: fd._render_numba(*args, cull=True, stage=k, slab_limits=lim, depth_tol=fd.DEPTH_TOL),
            repeat,
        )
    _, st0 = fd._render_numba(*args, cull=True, depth_tol=0.0)
    P = size * size
    m_full = full.alpha > 0.5
    res = {
        "s": wall,
        "cpu_s": cpu,
        "per_camera_us": wall / C * 1e6,
        "s_unstopped_depth_tol_0": times["unstopped"][0],
        "s_old_kernel": times["old_kernel"][0] if old is not None else None,
        "speedup_vs_old_kernel": times["old_kernel"][0] / wall if old is not None else None,
        "speedup_vs_unstopped": times["unstopped"][0] / wall,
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
            "composited_surfels_unstopped": float(st0[:, 2].mean()),
            "cells_scanned": float(st[:, 5].mean()),
            "surfels_tested": float(st[:, 6].mean()),
        },
        "pixel_evaluations_per_pixel": float(st[:, 3].mean() / P),
        "pixel_evaluations_per_pixel_unstopped": float(st0[:, 3].mean() / P),
        "opaque_pixel_fraction": float((out.alpha > 0.5).float().mean()),
        "finished_pixel_fraction_T_below_1e-4_unstopped": float((full.alpha > 1 - 1e-4).float().mean()),
        "agreement_stopped_vs_unstopped_all_cameras": _agreement(out, full, m_full),
    }
    if old is not None:
        res["agreement_unstopped_vs_old_kernel_all_cameras"] = _agreement(
            full, old.render_depth(*args), m_full
        )
    # Reference rasteriser on a subset of the same cameras, scaled to all of them.
    sub = cams[torch.arange(min(ref_cameras, C))]
    colors = torch.ones(len(obj["means"]), 3)
    ref_args = (obj["means"], obj["quats"], obj["scales"], obj["opacities"], colors, sub)
    t_ref, _ = _time(lambda: rasterize(*ref_args), 1)
    ref = rasterize(*ref_args)
    m = ref.alpha > 0.5
    res["reference"] = {
        "cameras_timed": len(sub),
        "s_on_subset": t_ref,
        "s_scaled_to_all": t_ref * C / len(sub),
        "note": f"reference rasterize timed on the first {len(sub)} cameras and scaled linearly to {C}",
    }
    res["speedup_vs_reference"] = t_ref * C / len(sub) / wall
    res["agreement_on_subset"] = _agreement(fd.render_depth(*args[:4], sub), ref, m)
    res["agreement_on_subset_unstopped"] = _agreement(fd.render_depth(*args[:4], sub, depth_tol=0.0), ref, m)
    return res


def j2gs_cameras(frames: int = 10, seed: int = 0, gaussians=None):
    """The real J2GS layout: the demo window's joints (gshoi/assets/demo noisy.npz, first
    ``frames`` frames) × the 25 anchors of J2GSRepresentation's defaults (8×8 px, 8°, near 1 mm,
    far 1 m) on the demo's fitted Gaussians (or on ``gaussians``, another fit of the demo object)
    → (gaussians dict, Cameras [F·21·A], F, A, eye–anchor distances [F·21·A] m). Camera order
    as in gshoi.reprs.j2gs: frame, joint, anchor."""
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.ply import read_ply
    from gshoi.hand import OpenHand
    from gshoi.render.fast_depth import joint_cameras
    from gshoi.reprs import j2gs
    from gshoi.reprs.anchor_selection import select_anchors

    demo = Path(__file__).resolve().parents[1] / "gshoi" / "assets" / "demo"
    track = PoseTrack.load(demo / "noisy.npz").frames(slice(0, frames))
    g = read_ply(demo / "gaussians.ply") if gaussians is None else gaussians
    with torch.no_grad():
        J = (
            OpenHand()
            .forward(
                track.pose.float(),
                torch.from_numpy(track.trans).float(),
                torch.from_numpy(track.shape).float(),
            )
            .keypoints
        )
    rep = j2gs.J2GSRepresentation()
    sel = select_anchors(
        J, g.means, rep.num_anchors, t_c=rep.t_c, generator=torch.Generator().manual_seed(seed)
    )
    F, A = J.shape[0], len(sel.index)
    anchors = g.means[sel.index]
    eyes = J[:, :, None, :].expand(F, 21, A, 3).reshape(-1, 3)
    targets = anchors[None, None].expand(F, 21, A, 3).reshape(-1, 3)
    cams = joint_cameras(
        eyes, targets, fov_deg=j2gs.DEFAULT_FOV_DEG, size=j2gs.DEFAULT_SIZE, near=j2gs.DEFAULT_NEAR,
        far=j2gs.DEFAULT_FAR,
    )  # fmt: skip
    obj = {"means": g.means, "quats": g.quats, "scales": g.scales, "opacities": g.opacities}
    return obj, cams, F, A, (eyes - targets).norm(dim=-1)


def candidate_sharing(obj, cams, F: int, A: int) -> dict:
    """How many surfels pass the kernel's cheap per-surfel reach tests (the 2D term, or the 3D
    box test of _depth_reach._reach3d_box, any depth) per camera, and in the union over the
    cameras that look at one anchor: the same joint over the F frames, the 21 joints of one
    frame, all 21·F cameras. A shared candidate list per group would be scanned instead of the
    grid: it pays only where the union stays near the per-camera count."""
    from gshoi.render.culling import surfel_bounds

    V = cams.viewmats.double()
    p = torch.einsum("cij,nj->cni", V[:, :3, :3], obj["means"].double()) + V[:, None, :3, 3]
    r3, m2 = surfel_bounds(obj["scales"].double(), obj["opacities"].double())
    K, W, H = cams.Ks.double(), int(cams.width), int(cams.height)
    sx0, sx1 = ((0.5 - K[:, 0, 2]) / K[:, 0, 0])[:, None], ((W - 0.5 - K[:, 0, 2]) / K[:, 0, 0])[:, None]
    sy0, sy1 = ((0.5 - K[:, 1, 2]) / K[:, 1, 1])[:, None], ((H - 0.5 - K[:, 1, 2]) / K[:, 1, 1])[:, None]
    x, y, z = p.unbind(-1)
    near, far = cams.near.double()[:, None], cams.far.double()[:, None]
    h0, h1 = torch.maximum(z - r3, near), torch.minimum(z + r3, far)
    box = (
        (h0 <= h1)
        & (x >= torch.minimum(sx0 * h0, sx0 * h1) - r3)
        & (x <= torch.maximum(sx1 * h0, sx1 * h1) + r3)
    )
    box &= (y >= torch.minimum(sy0 * h0, sy0 * h1) - r3) & (y <= torch.maximum(sy1 * h0, sy1 * h1) + r3)
    mx, my = m2 / K[:, 0, 0][:, None], m2 / K[:, 1, 1][:, None]
    in2 = (
        (z <= far)
        & (x >= (sx0 - mx) * z)
        & (x <= (sx1 + mx) * z)
        & (y >= (sy0 - my) * z)
        & (y <= (sy1 + my) * z)
    )
    cand = ((box | in2) & (z > near)).reshape(F, 21, A, -1)
    mean = lambda t: float(t.sum(-1).double().mean())  # noqa: E731
    return {
        "per_camera": mean(cand),
        "union_same_joint_and_anchor_over_frames": mean(cand.any(0)),
        "union_one_frame_21_joints_same_anchor": mean(cand.any(1)),
        "union_all_cameras_of_an_anchor": mean(cand.any(0).any(0)),
        "surfels": int(cand.shape[-1]),
        "test": "centre z > near and (2D reach of the image rectangle or 3D box reach), any depth",
    }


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
    ap.add_argument("--sizes", default="8,16")
    ap.add_argument(
        "--fit", action="store_true", help="also fit 5k surfels to the mug and time on it (minutes)"
    )
    ap.add_argument("--rgb", action="store_true", help="also time reference RGB renders of 30k surfels")
    ap.add_argument(
        "--old-rev", default=None, help="git revision of the old kernel (default: before issue 17)"
    )
    ap.add_argument("--no-old", action="store_true", help="skip the old-kernel comparison (needs git)")
    ap.add_argument("--no-j2gs", action="store_true", help="skip the real J2GS layout (demo window)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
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

    old = None
    if not args.no_old:
        from _old_render import BASELINE_REV, load_old_render

        rev = args.old_rev or BASELINE_REV
        t0 = time.perf_counter()
        old = load_old_render(rev)
        old.render_depth(obj["means"], obj["quats"], obj["scales"], obj["opacities"], cams)
        result["old_kernel"] = {"rev": rev, "first_call_s": time.perf_counter() - t0}
    result["depth_tol_m"] = fd.DEPTH_TOL
    sizes = [int(s) for s in args.sizes.split(",")]
    targets = {8: 0.030, 16: 0.100}
    for size in sizes:
        r = bench_fast(obj, args.cameras, size, args.ref_cameras, args.repeat, args.seed, old)
        r["breakdown_wall_s"]["grid_index_build_once"] = t_grid
        result[f"fast_depth_{size}x{size}"] = r
        result[f"fast_depth_{size}x{size}_s"] = r["s"]
    result["torch_backend_cpu_16x16"] = bench_torch_backend(obj, args.cameras, 16, 128, args.seed)
    # A real fit: the shipped demo object's Gaussians (bottle, fitted by gshoi object fit).
    from gshoi.gaussians.ply import read_ply

    demo = read_ply(Path(__file__).resolve().parents[1] / "gshoi" / "assets" / "demo" / "gaussians.ply")
    dobj = {"means": demo.means, "quats": demo.quats, "scales": demo.scales, "opacities": demo.opacities}
    result["fitted_demo_object"] = {"source": "gshoi/assets/demo/gaussians.ply", "surfels": len(demo.means)}
    for size in sizes:
        r = bench_fast(dobj, args.cameras, size, args.ref_cameras, args.repeat, args.seed, old)
        result[f"fast_depth_{size}x{size}_on_fitted_demo"] = r
        result[f"fast_depth_{size}x{size}_on_fitted_demo_s"] = r["s"]
    if not args.no_j2gs:
        jobj, jcams, F, A, dist = j2gs_cameras(seed=args.seed)
        r = bench_fast(
            jobj, len(jcams), int(jcams.width), args.ref_cameras, args.repeat, args.seed, old, jcams
        )
        qs = (("p5", 0.05), ("p50", 0.5), ("p95", 0.95))
        r["layout"] = {
            "frames": F, "joints": 21, "anchors": A, "cameras": len(jcams),
            "eye_anchor_distance_mm": {q: float(dist.quantile(v) * 1e3) for q, v in qs},
            "settings": "gshoi.reprs.j2gs defaults: 8x8 px, 8 deg, near 1 mm, far 1 m; demo",
        }  # fmt: skip
        r["candidate_sharing"] = candidate_sharing(jobj, jcams, F, A)
        result["fast_depth_j2gs_demo_window"] = r
        result["fast_depth_j2gs_demo_window_s"] = r["s"]
    result["targets_s"] = {f"{k}x{k}": v for k, v in targets.items()}
    result["targets_met"] = {
        f"{k}x{k}{suffix}": result[f"fast_depth_{k}x{k}{suffix}_s"] <= v
        for k, v in targets.items()
        if k in sizes
        for suffix in ("", "_on_fitted_demo")
    }
    result["load_average_at_end"] = os.getloadavg()

    if not args.rgb:
        result["rgb_256_30k_s"] = result["rgb_512_30k_s"] = None
    else:
        for size in (256, 512):
            r = bench_rgb(mesh, size, args.seed)
            result[f"rgb_{size}_30k_s"] = r.pop("s")
            result[f"rgb_{size}_30k"] = r
    if not args.fit:
        result["object_fit_5k_s"] = None
        result["object_fit_5k"] = {"reason": "skipped (no --fit)"}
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
            fr = bench_fast(fobj, args.cameras, 16, args.ref_cameras, args.repeat, args.seed, old)
            result["fast_depth_16x16_on_fitted_5k_s"] = fr["s"]
            result["fast_depth_16x16_on_fitted_5k"] = {
                k: fr[k] for k in ("per_camera", "pixel_evaluations_per_pixel", "opaque_pixel_fraction",
                                   "speedup_vs_reference", "speedup_vs_old_kernel", "agreement_on_subset",
                                   "agreement_stopped_vs_unstopped_all_cameras")
            }  # fmt: skip
        else:
            result["object_fit_5k"] = {"reason": r.get("reason")}
    text = json.dumps(with_versions(result), indent=1, default=float)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
