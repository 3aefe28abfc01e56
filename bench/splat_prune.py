"""Would pruning help? Per-surfel contribution over an object fit's views, and how far J2GS depth
moves when the weakest surfels go; prints ONE JSON object (and writes it to --out).

Contribution of surfel i = Σ over the views' pixels of its compositing weight w_i = α_i T_i:
the gradient of Σ rgb with respect to a constant colour 1 (reference rasteriser, exact). The
views are the fit's rig (gshoi.gaussians.object_fit.rig: 48 + 8 Fibonacci views, 40°, 96 px)
around the object. Pruned at each threshold, the fast renderer re-renders the real J2GS layout
(bench/splat.py j2gs_cameras: demo window, 5,250 cameras) and the expected depth's change where
alpha > 0.5 is reported (issue 17 asks for ≤ 0.1 mm).

    .venv/bin/python bench/splat_prune.py [--thresholds 0,0.01,0.1,1] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.append(str(Path(__file__).resolve().parent))  # bench/splat.py (last: bench/sim.py ≠ sim/)

from gshoi.versions import with_versions


def contribution(obj, *, views: int = 48, heldout: int = 8, size: int = 96, seed: int = 0) -> torch.Tensor:
    """Σ_pixels w_i per surfel [N] over the fit rig's views (reference rasteriser, float32)."""
    from gshoi.gaussians.object_fit import FitConfig, fibonacci_sphere, rig
    from gshoi.render.reference import rasterize

    m = obj["means"].double().numpy()
    centre = 0.5 * (m.min(0) + m.max(0))
    radius = float(np.linalg.norm(m - centre, axis=1).max())
    rng = np.random.default_rng(seed)
    dirs = np.concatenate([fibonacci_sphere(views, rng), fibonacci_sphere(heldout, rng)])
    cams = rig(centre, radius, dirs, fov_deg=FitConfig().fov_deg, size=size)
    total = torch.zeros(len(m))
    for i in range(0, len(cams), 8):
        c = torch.ones(len(m), 1, requires_grad=True)
        out = rasterize(obj["means"], obj["quats"], obj["scales"], obj["opacities"], c,
                        cams[torch.arange(i, min(i + 8, len(cams)))])  # fmt: skip
        out.rgb.sum().backward()
        total += c.grad[:, 0]
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--thresholds", default="0,0.01,0.1,1", help="prune surfels with contribution ≤ these")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from splat import j2gs_cameras

    from gshoi.render.fast_depth import render_depth

    obj, cams, _, _, _ = j2gs_cameras()
    t0 = time.perf_counter()
    tot = contribution(obj)
    t_c = time.perf_counter() - t0
    args_ = (obj["means"], obj["quats"], obj["scales"], obj["opacities"])
    full = render_depth(*args_, cams)
    mask = full.alpha > 0.5
    q = torch.tensor([0.0, 0.01, 0.05, 0.5])
    result: dict = {
        "bench": "splat_prune",
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "load_average": os.getloadavg(),
        "object": "gshoi/assets/demo/gaussians.ply",
        "surfels": len(tot),
        "views": "object_fit rig: 48 + 8 Fibonacci views, 96x96",
        "contribution_s": t_c,
        "contribution_pixels_of_weight": dict(
            zip(("min", "p1", "p5", "p50"), tot.quantile(q).tolist(), strict=True)
        ),
        "pruned": [],
    }
    for thr in (float(t) for t in args.thresholds.split(",")):
        keep = tot > thr
        entry = {"threshold": thr, "removed": int((~keep).sum())}
        if entry["removed"]:
            pr = render_depth(*(a[keep] for a in args_), cams)
            d = (pr.depth_expected - full.depth_expected)[mask].abs().double()
            entry |= {
                "j2gs_depth_change_mm_where_alpha_gt_0.5": {"max": float(d.max() * 1e3),
                                                           "p99": float(d.quantile(0.99) * 1e3)},
                "alpha_mask_flips": int(((pr.alpha > 0.5) != mask).sum()),
            }  # fmt: skip
        result["pruned"].append(entry)
    text = json.dumps(with_versions(result), indent=1, default=float)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
