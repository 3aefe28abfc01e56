"""How far the fast renderer's early stop moves J2GS features and GDP results; prints ONE JSON object.

Everything runs in one process with three renderers: "stopped" (``render_depth``'s default,
early stop with ``depth_tol`` = gshoi.render.culling.DEPTH_TOL, float32 compositing for the
float32 Gaussians), "unstopped" (``depth_tol=0``: the T < 1e-4 rule alone, as the reference
rasteriser) and "old" (the kernel before issue 17, bench/_old_render.py). Compared:

* J2GS on the demo window (first 10 frames of gshoi/assets/demo noisy.npz and its fitted
  Gaussians, 5,250 joint cameras at the shipped settings): expected depth where alpha > 0.5,
  the surface points P̄, the features x (in mm, × L), hit masks, and the render time;
* GDP on the demo window (fast and paper methods) and on bench/gdp.py's soda-can side grasp
  with extra flexion (fast method): fingers fixed, per-finger steps, penetration depths, poses.

    .venv/bin/python bench/splat_effects.py [--frames 10] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.append(str(Path(__file__).resolve().parent))  # bench/_old_render.py (last: bench/sim.py ≠ sim/)

from gshoi.versions import with_versions

DEMO = Path(__file__).resolve().parents[1] / "gshoi" / "assets" / "demo"


@contextmanager
def renderer(variant: str, old=None):
    """Make every caller of gshoi.render.fast_depth.render_depth use one variant for a while:
    "stopped" (the default), "unstopped" (depth_tol=0) or "old" (the kernel before issue 17)."""
    from gshoi.render import fast_depth
    from gshoi.render.culling import DEPTH_TOL

    new = fast_depth.render_depth
    if variant == "old":
        fast_depth.render_depth = lambda *a, depth_tol=None, **k: old.render_depth(*a, **k)
    else:
        tol = DEPTH_TOL if variant == "stopped" else 0.0
        fast_depth.render_depth = lambda *a, depth_tol=None, **k: new(*a, depth_tol=tol, **k)
    try:
        yield
    finally:
        fast_depth.render_depth = new


def _j2gs_compare(a, b, xa, xb, rep) -> dict:
    """How far context b (and features xb) moved from a."""
    hit = a.hit & b.hit
    dp = (a.points - b.points).norm(dim=-1)[hit].double()
    return {
        "hit_mask_changes": int((a.hit != b.hit).sum()),
        "surface_points_max_mm_all_hit_pixels": float(dp.max() * 1e3) if dp.numel() else 0.0,
        "surface_mean_Pbar_max_mm": float((a.surface - b.surface).norm(dim=-1).max() * 1e3),
        "features_max_abs_mm": float((xa[..., :4] - xb[..., :4]).abs().max() * rep.scale * 1e3),
        "hit_fraction_max_abs": float((xa[..., 4] - xb[..., 4]).abs().max()),
        "weights_max_abs": float((a.weights - b.weights).abs().max()),
    }


def _depth_compare(got, want) -> dict:
    """Raw depth maps: expected depth where want's alpha > 0.5, median, alpha."""
    m = want.alpha > 0.5
    dd = (got.depth_expected - want.depth_expected).abs()[m].double()
    return {
        "depth_expected_where_alpha_gt_0.5_mm": {
            "max": float(dd.max() * 1e3),
            "p99": float(dd.quantile(0.99) * 1e3),
            "mean": float(dd.mean() * 1e3),
        },
        "depth_median_max_abs_mm_where_alpha_gt_0.5": float(
            (got.depth_median - want.depth_median).abs()[m].max() * 1e3
        ),
        "alpha_max_abs": float((got.alpha - want.alpha).abs().max()),
    }


def _j2gs(joints: torch.Tensor, gaussians, seed: int, old) -> dict:
    """J2GS context, features and depth maps of the three variants (same anchors)."""
    from gshoi.render import fast_depth
    from gshoi.reprs.j2gs import J2GSRepresentation

    rep = J2GSRepresentation()
    idx = rep.context(joints, gaussians, generator=torch.Generator().manual_seed(seed)).anchor_idx  # warm
    variants = ("old", "unstopped", "stopped") if old is not None else ("unstopped", "stopped")
    ctx, times, maps = {}, {}, {}
    F, A = joints.shape[0], idx.shape[0]
    eyes = joints[:, :, None, :].expand(F, 21, A, 3).reshape(-1, 3)
    tgt = gaussians.means[idx][None, None].expand(F, 21, A, 3).reshape(-1, 3)
    cams = fast_depth.joint_cameras(eyes, tgt, fov_deg=rep.fov_deg, size=rep.size, near=rep.near, far=rep.far)
    g = gaussians
    for _ in range(3):  # interleaved repeats: the machine is shared
        for v in variants:
            with renderer(v, old):
                ctx[v] = rep.context(joints, gaussians, anchor_idx=idx)
                maps[v] = fast_depth.render_depth(g.means, g.quats, g.scales, g.opacities, cams)
            t = ctx[v].extras["render_s"]
            times[v] = min(times.get(v, t), t)
    x = {v: rep.encode(joints, ctx[v]) for v in variants}
    out = {"cameras": int(cams.viewmats.shape[0]), "settings": rep.config,
           "opaque_pixel_fraction": float((maps["stopped"].alpha > 0.5).float().mean()),
           "render_s_best_of_3": times}  # fmt: skip
    pairs = [("stopped_vs_unstopped", "unstopped")] + ([("stopped_vs_old_kernel", "old")] if old else [])
    for name, ref in pairs:
        out[name] = {
            **_depth_compare(maps["stopped"], maps[ref]),
            **_j2gs_compare(ctx[ref], ctx["stopped"], x[ref], x["stopped"], rep),
        }
    if old is not None:
        out["render_speedup_vs_old_kernel"] = times["old"] / times["stopped"]
    return out


def _gdp(hand, pose, trans, gaussians, label: str, old, methods=("fast", "paper")) -> dict:
    """GDP with the three renderer variants; the same decisions?"""
    from gshoi.gdp import depenetrate

    variants = ("old", "unstopped", "stopped") if old is not None else ("unstopped", "stopped")
    res = {"case": label}
    for method in methods:
        r = {}
        for v in variants:
            with renderer(v, old):
                r[v] = depenetrate(hand, pose, trans, gaussians, method=method)
        b = r["stopped"]
        row = {
            "fingers_penetrating": b.stats["fingers_penetrating"],
            "fingers_fixed": b.stats["fingers_fixed"],
            "time_s": {v: r[v].stats["time_s"] for v in variants},
        }
        for v in variants[:-1]:
            a = r[v]
            pa, pb = np.array(a.stats["final_pd_mm"]), np.array(b.stats["final_pd_mm"])
            ia, ib = np.array(a.stats["initial_pd_mm"]), np.array(b.stats["initial_pd_mm"])
            row[f"stopped_vs_{v}"] = {
                "same_fingers_fixed": a.stats["fingers_fixed"] == b.stats["fingers_fixed"],
                "same_steps": a.stats["steps"] == b.stats["steps"],
                "same_unfreed": a.stats["unfreed"] == b.stats["unfreed"],
                "pose_max_abs_diff_rad": float((a.pose.double() - b.pose.double()).abs().max()),
                "initial_pd_max_abs_diff_mm": float(np.abs(ia - ib).max()) if ia.size else 0.0,
                "final_pd_max_abs_diff_mm": float(np.abs(pa - pb).max()) if pa.size else 0.0,
            }
        res[method] = row
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--old-rev", default=None, help="git revision of the old kernel (default: before issue 17)"
    )
    ap.add_argument("--no-old", action="store_true", help="skip the old kernel (needs git)")
    args = ap.parse_args()
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.ply import read_ply
    from gshoi.hand import OpenHand
    from gshoi.render.culling import DEPTH_TOL

    old = None
    if not args.no_old:
        from _old_render import BASELINE_REV, load_old_render

        old = load_old_render(args.old_rev or BASELINE_REV)
    hand = OpenHand()
    track = PoseTrack.load(DEMO / "noisy.npz").frames(slice(0, args.frames))
    gauss = read_ply(DEMO / "gaussians.ply")
    pose, trans = track.pose.float(), torch.from_numpy(track.trans).float()
    shape = torch.from_numpy(track.shape).float()
    with torch.no_grad():
        joints = hand.forward(pose, trans, shape).keypoints
    result: dict = {
        "bench": "splat_effects",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "load_average_at_start": os.getloadavg(),
        "depth_tol_m": DEPTH_TOL,
        "demo": {
            "object": "bottle-0000 (gshoi/assets/demo)",
            "frames": args.frames,
            "surfels": int(gauss.means.shape[0]),
        },
        "j2gs_demo": _j2gs(joints, gauss, args.seed, old),
        "gdp_demo_noisy_window": _gdp(hand, pose, trans, gauss, "demo noisy window", old),
    }
    try:  # bench/gdp.py's penetrating case: soda-can side grasp with extra flexion
        from gshoi.data.shapes import make_shape
        from gshoi.gaussians.synthetic import synthetic_object_gaussians
        from gshoi.gdp.cameras import FINGER_JOINT_IDS
        from sim.constructed_grasp import side_grasp

        mesh = make_shape("cylinder")
        g_pose, g_trans = side_grasp(hand, mesh, approach="+x", height=0.5)
        can = synthetic_object_gaussians(mesh, seed=args.seed)
        F = args.frames
        gen = torch.Generator().manual_seed(args.seed)
        with torch.no_grad():
            eul = hand.pose_to_euler(g_pose.double()[None]).repeat(F, 1, 1)
            ramp = torch.linspace(0.5, 1.0, F, dtype=torch.float64)[:, None] * 0.35
            jj = torch.as_tensor(FINGER_JOINT_IDS.reshape(-1) - 1)
            eul[:, jj, 2] += ramp + 0.03 * torch.randn(F, 15, generator=gen, dtype=torch.float64)
            can_pose = hand.euler_to_pose(eul, g_pose.double()[0].expand(F, 3)).float()
        result["gdp_can_side_grasp"] = _gdp(
            hand, can_pose, g_trans[None].repeat(F, 1), can, "bench/gdp.py case", old, methods=("fast",)
        )
    except ImportError as exc:  # sim/ is not installed
        result["gdp_can_side_grasp"] = {"skipped": str(exc)}
    print(json.dumps(with_versions(result), indent=1, default=float))


if __name__ == "__main__":
    main()
