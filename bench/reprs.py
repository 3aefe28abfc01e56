"""Time and accuracy of the hand–object representations; prints one JSON object.

    python bench/reprs.py [--family mug] [--synthetic] [--windows 3] [--threads 2] [--quick]

Setup: a procedural object (``make_object``) with Gaussians from a quick real 2DGS fit
(``fit_object_gaussians``, 2000 surfels; ``--synthetic`` uses the as-if-trained builder
instead), side grasps from ``sim.constructed_grasp.side_grasp`` (one per approach direction) held over
10 frames while the hand slides 1 mm/frame, and noisy joints = GT + per-frame translation
N(0, 10 mm) + per-joint N(0, 8 mm) per axis (input MPJPE ≈ 22 mm, like the benchmark's 23).

Timing: one 10-frame window (context from the noisy joints), split into anchor selection,
render and unprojection, median of 3 after a warm-up; encode/decode times too.

Accuracy ("oracle mismatch"): an ideal denoiser outputs the clean features
x* = encode(J_gt, ctx(J_gt, same anchors)); decoding them with the context seen from the
NOISY joints gives MPJPE(decode(x*, ctx_noisy), J_gt) — the error the surface-point
mismatch alone causes. ``refined`` decodes again with the context rebuilt at the decoded
joints (one iteration). ``surface_mm``: mean |SDF| of the surface points P̄ against the GT
mesh (how well the splatted depth finds the surface). The anchor baseline has zero
mismatch by construction (anchors are fixed points), so only its time is reported.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gshoi.mesh import MeshSDF
from gshoi.versions import with_versions

# bench/sim.py would shadow the top-level sim package: put the repository root first.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def setup(family: str, synthetic: bool, windows: int):
    from gshoi.data.families import make_object
    from gshoi.hand import load_hand

    mesh = make_object(family, 0)
    t0 = time.perf_counter()
    if synthetic:
        from gshoi.gaussians.synthetic import synthetic_object_gaussians

        g = synthetic_object_gaussians(mesh, seed=0)
    else:
        from gshoi.gaussians.object_fit import fit_object_gaussians

        g, _ = fit_object_gaussians(
            mesh, num_gaussians=2000, iters=120, image_size=64, views=32, threads=1, progress=False
        )
    fit_s = time.perf_counter() - t0
    from sim.constructed_grasp import side_grasp

    hand = load_hand("openhand")
    rng = np.random.default_rng(0)
    out = []
    for approach in ("+x", "-x", "+y", "-y")[:windows]:
        pose, trans = side_grasp(hand, mesh, approach=approach)
        n = -torch.tensor({"+x": [1, 0, 0], "-x": [-1, 0, 0], "+y": [0, 1, 0], "-y": [0, -1, 0]}[approach])
        slide = torch.linspace(-5e-3, 4e-3, 10)[:, None] * n.float()  # approaching, 1 mm/frame
        with torch.no_grad():
            kp = hand.forward(pose[None].expand(10, 16, 3), trans[None] + slide).keypoints
        noise = rng.normal(0, 0.01, (10, 1, 3)) + rng.normal(0, 0.008, (10, 21, 3))
        out.append((kp.float(), kp.float() + torch.as_tensor(noise, dtype=torch.float32)))
    return mesh, g, out, fit_s


def mpjpe_mm(a, b) -> float:
    return float((a - b).norm(dim=-1).mean()) * 1e3


def sdf_abs_mm(mesh, pts) -> float:
    s = MeshSDF.of(mesh).distance(pts.reshape(-1, 3).double().numpy())
    return float(np.abs(s).mean()) * 1e3


def timing(rep, g, J, repeats=3):
    rows = []
    for r in range(repeats + 1):
        t0 = time.perf_counter()
        ctx = rep.context(J, g, generator=torch.Generator().manual_seed(r))
        t1 = time.perf_counter()
        x = rep.encode(J, ctx)
        t2 = time.perf_counter()
        rep.decode(x, ctx)
        t3 = time.perf_counter()
        e = ctx.extras
        row = {"total_s": t1 - t0, "anchor_s": e.get("anchor_s", t1 - t0), "render_s": e.get("render_s", 0.0)}
        rows.append(
            {**row, "unproject_s": e.get("unproject_s", 0.0), "encode_s": t2 - t1, "decode_s": t3 - t2}
        )
    rows = rows[1:]  # drop the warm-up
    return {k: round(statistics.median(r[k] for r in rows), 4) for k in rows[0]}


def accuracy(rep, mesh, g, wins, seed=0):
    base, refined, surf, hit, ts = [], [], [], [], []
    for w, (Jg, Jn) in enumerate(wins):
        t0 = time.perf_counter()
        ctx_n = rep.context(Jn, g, generator=torch.Generator().manual_seed(seed + w))
        ts.append(time.perf_counter() - t0)
        ctx_g = rep.context(Jg, g, anchor_idx=ctx_n.anchor_idx)
        x = rep.encode(Jg, ctx_g)
        base.append(mpjpe_mm(rep.decode(x, ctx_n), Jg))
        refined.append(mpjpe_mm(rep.decode_refined(x, ctx_n, g, iterations=1), Jg))
        surf.append(sdf_abs_mm(mesh, ctx_g.surface[ctx_g.hit_frac > 0]))
        hit.append(float(ctx_g.hit_frac.mean()))
    m = lambda v: round(float(np.mean(v)), 3)  # noqa: E731
    return {"mismatch_mm": m(base), "refined_mm": m(refined), "surface_mm": m(surf), "hit_frac": m(hit),
            "window_s": m(ts)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--family", default="mug")
    ap.add_argument("--synthetic", action="store_true", help="as-if-trained Gaussians instead of a fit")
    ap.add_argument("--windows", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="defaults only, no sweep")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    os.environ.setdefault("NUMBA_NUM_THREADS", str(args.threads))
    import numba

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    from gshoi.reprs import get_representation

    mesh, g, wins, fit_s = setup(args.family, args.synthetic, args.windows)
    input_mm = float(np.mean([mpjpe_mm(n, gt) for gt, n in wins]))
    rep_j, rep_a = get_representation("j2gs"), get_representation("anchor")
    result = {
        "setup": {
            "family": args.family,
            "gaussians": int(g.means.shape[0]),
            "fit_s": round(fit_s, 1),
            "synthetic": args.synthetic,
            "windows": len(wins),
            "threads": args.threads,
            "input_mpjpe_mm": round(input_mm, 2),
        },
        "timing_per_window": {
            "j2gs": {"config": rep_j.config, **timing(rep_j, g, wins[0][1])},
            "anchor": {"config": rep_a.config, **timing(rep_a, g, wins[0][1])},
        },
        "default_accuracy": accuracy(rep_j, mesh, g, wins),
    }
    if not args.quick:
        sweep = []
        grid = itertools.product((8, 16, 25), (4, 8, 16), (4.0, 8.0, 16.0), ("expected", "median"))
        for n_a, size, fov, depth in grid:
            rep = get_representation("j2gs", n_anchors=n_a, size=size, fov_deg=fov, depth=depth)
            sweep.append(
                {"n_a": n_a, "size": size, "fov_deg": fov, "depth": depth, **accuracy(rep, mesh, g, wins)}
            )
        result["sweep"] = sweep
        result["weight_sigma"] = [
            {"weight_sigma": sg, **accuracy(get_representation("j2gs", weight_sigma=sg), mesh, g, wins)}
            for sg in (0.0, 0.002, 0.005, 0.01)
        ]
    print(json.dumps(with_versions(result)))


if __name__ == "__main__":
    main()
