"""How far the fast renderer's early stop moves J2GS features and GDP results; prints ONE JSON object.

Everything runs twice in one process: with ``render_depth``'s default early stop
(``depth_tol`` = gshoi.render.culling.DEPTH_TOL) and with ``depth_tol=0`` (the T < 1e-4 rule
alone, as the reference rasteriser). Compared:

* J2GS on the demo window (first 10 frames of gshoi/assets/demo noisy.npz and its fitted
  Gaussians, 5,250 joint cameras at the shipped settings): expected depth where alpha > 0.5,
  the surface points P̄, the features x (in mm, × L), hit masks, and the render time;
* GDP (fast and paper methods) on the demo window and on bench/gdp.py's soda-can side grasp
  with extra flexion: fingers fixed, per-finger steps, final penetration depths, poses.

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

from gshoi.versions import with_versions

DEMO = Path(__file__).resolve().parents[1] / "gshoi" / "assets" / "demo"


@contextmanager
def depth_tol(value: float):
    """Temporarily change render_depth's default early-stop tolerance (every caller picks it up)."""
    from gshoi.render import fast_depth

    kw = fast_depth.render_depth.__kwdefaults__
    old = kw["depth_tol"]
    kw["depth_tol"] = value
    try:
        yield
    finally:
        kw["depth_tol"] = old


def _j2gs(joints: torch.Tensor, gaussians, seed: int) -> dict:
    """J2GS context and features with and without the early stop (same anchors)."""
    from gshoi.render.culling import DEPTH_TOL
    from gshoi.render.fast_depth import joint_cameras, render_depth
    from gshoi.reprs.j2gs import J2GSRepresentation

    rep = J2GSRepresentation()
    idx = rep.context(joints, gaussians, generator=torch.Generator().manual_seed(seed)).anchor_idx  # warm
    out, ctxs = {}, {}
    for _ in range(2):  # twice, interleaved: the machine is shared
        for name, tol in (("unstopped", 0.0), ("stopped", DEPTH_TOL)):
            with depth_tol(tol):
                ctxs[name] = rep.context(joints, gaussians, anchor_idx=idx)
            t = ctxs[name].extras["render_s"]
            out[f"render_s_{name}"] = min(out.get(f"render_s_{name}", t), t)
    a, b = ctxs["unstopped"], ctxs["stopped"]
    xa, xb = rep.encode(joints, a), rep.encode(joints, b)
    # Raw depth maps of the same cameras, for the per-pixel figure.
    F, A = joints.shape[0], a.anchor_idx.shape[0]
    eyes = joints[:, :, None, :].expand(F, 21, A, 3).reshape(-1, 3)
    tgt = gaussians.means[a.anchor_idx][None, None].expand(F, 21, A, 3).reshape(-1, 3)
    cams = joint_cameras(eyes, tgt, fov_deg=rep.fov_deg, size=rep.size, near=rep.near, far=rep.far)
    g = gaussians
    full = render_depth(g.means, g.quats, g.scales, g.opacities, cams, depth_tol=0.0)
    stop = render_depth(g.means, g.quats, g.scales, g.opacities, cams)
    m = full.alpha > 0.5
    dd = (stop.depth_expected - full.depth_expected).abs()[m].double()
    hit = a.hit & b.hit
    dp = (a.points - b.points).norm(dim=-1)[hit].double()
    return {
        "cameras": int(cams.viewmats.shape[0]),
        "settings": rep.config,
        "opaque_pixel_fraction": float(m.float().mean()),
        "depth_expected_where_alpha_gt_0.5_mm": {
            "max": float(dd.max() * 1e3),
            "p99": float(dd.quantile(0.99) * 1e3),
            "mean": float(dd.mean() * 1e3),
        },
        "depth_median_max_abs_mm": float((stop.depth_median - full.depth_median).abs().max() * 1e3),
        "alpha_max_shortfall": float((full.alpha - stop.alpha).max()),
        "hit_mask_changes": int((a.hit != b.hit).sum()),
        "surface_points_max_mm_all_hit_pixels": float(dp.max() * 1e3) if dp.numel() else 0.0,
        "surface_mean_Pbar_max_mm": float((a.surface - b.surface).norm(dim=-1).max() * 1e3),
        "features_max_abs_mm": float((xa[..., :4] - xb[..., :4]).abs().max() * rep.scale * 1e3),
        "hit_fraction_max_abs": float((xa[..., 4] - xb[..., 4]).abs().max()),
        "time": out,
    }


def _gdp(hand, pose, trans, gaussians, label: str) -> dict:
    """GDP (fast and paper) with and without the early stop; same decisions?"""
    from gshoi.gdp import depenetrate
    from gshoi.render.culling import DEPTH_TOL

    res = {}
    for method in ("fast", "paper"):
        r = {}
        for name, tol in (("unstopped", 0.0), ("stopped", DEPTH_TOL)):
            with depth_tol(tol):
                r[name] = depenetrate(hand, pose, trans, gaussians, method=method)
        a, b = r["unstopped"], r["stopped"]
        pa, pb = np.array(a.stats["final_pd_mm"]), np.array(b.stats["final_pd_mm"])
        res[method] = {
            "fingers_penetrating": [a.stats["fingers_penetrating"], b.stats["fingers_penetrating"]],
            "fingers_fixed": [a.stats["fingers_fixed"], b.stats["fingers_fixed"]],
            "same_steps": a.stats["steps"] == b.stats["steps"],
            "same_unfreed": a.stats["unfreed"] == b.stats["unfreed"],
            "pose_max_abs_diff_rad": float((a.pose.double() - b.pose.double()).abs().max()),
            "final_pd_max_abs_diff_mm": float(np.abs(pa - pb).max()) if pa.size else 0.0,
            "initial_pd_max_abs_diff_mm": float(
                np.abs(np.array(a.stats["initial_pd_mm"]) - np.array(b.stats["initial_pd_mm"])).max()
            ),
            "time_s": [a.stats["time_s"], b.stats["time_s"]],
        }
    return {"case": label, **res}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.ply import read_ply
    from gshoi.hand import OpenHand
    from gshoi.render.culling import DEPTH_TOL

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
        "j2gs_demo": _j2gs(joints, gauss, args.seed),
        "gdp_demo_noisy_window": _gdp(hand, pose, trans, gauss, "demo noisy window"),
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
            hand, can_pose, g_trans[None].repeat(F, 1), can, "bench/gdp.py case"
        )
    except ImportError as exc:  # sim/ is not installed
        result["gdp_can_side_grasp"] = {"skipped": str(exc)}
    print(json.dumps(with_versions(result), indent=1, default=float))


if __name__ == "__main__":
    main()
