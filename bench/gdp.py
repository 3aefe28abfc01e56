"""Benchmark of geometry-aware de-penetration (GDP); prints ONE JSON object.

A realistic case: a side grasp of a soda can (``sim.constructed_grasp.side_grasp``), repeated over a
10-frame window with extra flexion on every finger joint (growing over the window, plus a
little seeded noise) so that most fingers push into the can. The can's Gaussians are the
synthetic "as-if-trained" ones (surface surfels pushed slightly inwards plus interior ones).
Times the faithful walk (``method="paper"``) and the batched variant (``method="fast"``, with
1 thread and with the machine's default threads), reports iterations, depth maps rendered,
render calls, the agreement of the two (max Euler-angle difference, max per-finger PD
difference, same fingers fixed), the skeleton / skin penetration before and after (signed
distance to the can's mesh) and the keypoint error against the input pose (MPJPE), for the
default ``cap="input"`` and for the paper's literal ``cap="limit"`` (fast method).

    .venv/bin/python bench/gdp.py [--frames 10] [--extra 0.35] [--seed 0] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from gshoi.versions import with_versions

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _penetration(hand, mesh, pose, trans) -> dict:
    from gshoi.mesh import MeshSDF

    with torch.no_grad():
        out = hand.forward(pose, trans, with_vertices=True)
    kp = out.keypoints.double().numpy().reshape(-1, 3)
    v = out.vertices.double().numpy().reshape(-1, 3)
    sdf = MeshSDF.of(mesh)
    s_kp, s_v = sdf.distance(kp), sdf.distance(v)
    pen = np.clip(-s_v, 0, None)
    return {
        "keypoints_max_mm": float(np.clip(-s_kp, 0, None).max() * 1e3),
        "skin_max_mm": float(pen.max() * 1e3),
        "skin_mean_mm": float(pen.mean() * 1e3),  # GeneOH-style: non-penetrating vertices count 0
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--extra", type=float, default=0.35, help="extra flexion (rad) at the window's end")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of the fast variant (best kept)")
    args = ap.parse_args(argv)

    from gshoi.data.shapes import make_shape
    from gshoi.gaussians.synthetic import synthetic_object_gaussians
    from gshoi.gdp import GDPConfig, depenetrate
    from gshoi.gdp.cameras import FINGER_JOINT_IDS
    from gshoi.hand import OpenHand
    from sim.constructed_grasp import side_grasp

    hand = OpenHand()
    mesh = make_shape("cylinder")
    t = time.perf_counter()
    g_pose, g_trans = side_grasp(hand, mesh, approach="+x", height=0.5)
    grasp_s = time.perf_counter() - t
    gauss = synthetic_object_gaussians(mesh, seed=args.seed)

    F = args.frames
    gen = torch.Generator().manual_seed(args.seed)
    with torch.no_grad():
        eul = hand.pose_to_euler(g_pose.double()[None]).repeat(F, 1, 1)  # [F, 15, 3]
        ramp = torch.linspace(0.5, 1.0, F, dtype=torch.float64)[:, None] * args.extra
        joints = torch.as_tensor(FINGER_JOINT_IDS.reshape(-1) - 1)
        eul[:, joints, 2] += ramp + 0.03 * torch.randn(F, 15, generator=gen, dtype=torch.float64)
        pose = hand.euler_to_pose(eul, g_pose.double()[0].expand(F, 3)).float()
    trans = g_trans[None].repeat(F, 1)

    # Warm-up: loads the renderer's compiled kernels and builds the surfel index.
    t = time.perf_counter()
    depenetrate(hand, pose[:1], trans[:1], gauss, method="fast")
    first_call_s = time.perf_counter() - t

    load_start = os.getloadavg()[0]
    paper = depenetrate(hand, pose, trans, gauss, method="paper")
    runs = {}
    for name, cfg in (
        ("fast_1thread", GDPConfig(threads=1)),
        ("fast_default_threads", GDPConfig(threads=None)),
        ("fast_1thread_cap_limit", GDPConfig(threads=1, cap="limit")),
    ):
        best = None
        for _ in range(args.repeats):
            r = depenetrate(hand, pose, trans, gauss, method="fast", config=cfg)
            best = r if best is None or r.stats["time_s"] < best.stats["time_s"] else best
        runs[name] = best
    fast = runs["fast_1thread"]

    ea, eb = hand.pose_to_euler(paper.pose.double()), hand.pose_to_euler(fast.pose.double())

    def mpjpe_mm(p, ref) -> float:  # mean keypoint distance (mm) to the reference poses
        with torch.no_grad():
            a, b = hand.forward(p, trans).keypoints, hand.forward(ref, trans).keypoints
        return float((a - b).double().norm(dim=-1).mean() * 1e3)

    grasp = g_pose[None].expand(F, -1, -1)  # the "ground truth" the extra flexion perturbed

    pd_a, pd_b = np.array(paper.stats["final_pd_mm"]), np.array(fast.stats["final_pd_mm"])

    def summary(r) -> dict:
        s = r.stats
        return {
            "time_s": round(s["time_s"], 4),
            "ms_per_frame": round(1e3 * s["time_s"] / F, 2),
            "s_per_10_frame_window": round(10.0 * s["time_s"] / F, 4),
            "iterations": s["iterations"],
            "renders": s["renders"],
            "render_calls": s["render_calls"],
            "fingers_fixed": s["fingers_fixed"],
            "unfreed": len(s["unfreed"]),
            "cap": s["config"]["cap"],
            "mpjpe_vs_input_mm": round(mpjpe_mm(r.pose, pose), 3),
            "mpjpe_vs_grasp_mm": round(mpjpe_mm(r.pose, grasp), 3),
        }

    report = {
        "bench": "gdp",
        "case": f"side grasp of a soda can (make_shape('cylinder')), {F} frames, +{args.extra} rad ramp",
        "object_gaussians": int(gauss.means.shape[0]),
        "config": asdict(GDPConfig()),
        "fingers_penetrating": paper.stats["fingers_penetrating"],
        "input_mpjpe_vs_grasp_mm": round(mpjpe_mm(pose, grasp), 3),
        "paper": summary(paper),
        **{k: summary(v) for k, v in runs.items()},
        "speedup_fast_vs_paper": round(paper.stats["time_s"] / fast.stats["time_s"], 1),
        "agreement": {
            "max_angle_diff_deg": float(math.degrees(float((ea - eb).abs().max()))),
            "max_pd_diff_mm": float(np.abs(pd_a - pd_b).max()),
            "same_fingers_fixed": paper.stats["steps"].keys() == fast.stats["steps"].keys(),
            "same_steps": paper.stats["steps"] == fast.stats["steps"],
        },
        "bone_pd_mm_max": {
            "before": float(np.max(paper.stats["initial_pd_mm"])),
            "after": float(np.max(fast.stats["final_pd_mm"])),
        },
        "mesh_penetration": {
            "grasp": _penetration(hand, mesh, g_pose[None], g_trans[None]),
            "before": _penetration(hand, mesh, pose, trans),
            "after": _penetration(hand, mesh, fast.pose, trans),
            "after_cap_limit": _penetration(hand, mesh, runs["fast_1thread_cap_limit"].pose, trans),
        },
        "first_call_s": round(first_call_s, 3),
        "grasp_synthesis_s": round(grasp_s, 2),
        "machine": {
            "cpus": os.cpu_count(),
            "load_avg_1min_start": load_start,
            "load_avg_1min_end": os.getloadavg()[0],
            "python": platform.python_version(),
        },
        "command": "python bench/gdp.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    print(json.dumps(with_versions(report)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
