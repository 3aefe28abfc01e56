"""Hand-model benchmark: prints one JSON object.

    python bench/hand.py [--threads N] [--repeat R]

* FK throughput (keypoints of full hands per second) at batch 1 and 1,024;
* ``fit_pose`` time for one 10-frame track (cold start and warm start, with smoothness);
* skin LBS time (7k vertices) at batch 1 and 64;
* ``fit_pose`` keypoint error on the same track, so speed is never bought with accuracy.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch

from gshoi.hand import OpenHand, fit_pose
from gshoi.versions import with_versions


def _time(fn, repeat: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def random_pose(hand: OpenHand, n: int, g: torch.Generator) -> torch.Tensor:
    lim = hand.limits
    euler = lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(n, 15, 3, generator=g)
    return hand.euler_to_pose(euler, torch.randn(n, 3, generator=g))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=torch.get_num_threads())
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    hand = OpenHand()
    out: dict = {
        "bench": "hand",
        "threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "vertices": hand.num_vertices,
    }
    with torch.no_grad():
        for B in (1, 1024):
            pose = random_pose(hand, B, g)
            t = _time(lambda p=pose: hand(p), args.repeat)
            out[f"fk_batch{B}_s"] = t
            out[f"fk_batch{B}_hands_per_s"] = B / t
        for B in (1, 64):
            pose = random_pose(hand, B, g)
            t = _time(lambda p=pose: hand(p, with_vertices=True), args.repeat)
            out[f"lbs_batch{B}_s"] = t

    # A 10-frame track: a smooth sweep between two random in-limit poses, with 3 mm noise.
    e = hand.pose_to_euler(random_pose(hand, 2, g))
    w = torch.linspace(0, 1, 10).view(10, 1, 1)
    track = hand.euler_to_pose((1 - w) * e[0] + w * e[1], torch.zeros(10, 3))
    clean = hand(track, torch.zeros(10, 3)).keypoints
    noisy = clean + 0.003 * torch.randn(clean.shape, generator=g)
    cold = _time(lambda: fit_pose(hand, noisy, smooth_weight=0.02), max(1, args.repeat // 2))
    res = fit_pose(hand, noisy, smooth_weight=0.02)
    warm = _time(
        lambda: fit_pose(
            hand, noisy, smooth_weight=0.02, init_pose=res.pose, init_trans=res.trans, iterations=5
        ),
        args.repeat,
    )
    exact = fit_pose(hand, clean)
    out.update(
        {
            "fit_track10_cold_s": cold,
            "fit_track10_warm5_s": warm,
            "fit_track10_noisy_kp_err_mm": float(res.keypoint_error.mean()) * 1e3,
            "fit_track10_clean_kp_err_mm": float(exact.keypoint_error.mean()) * 1e3,
            "fit_iterations": res.iterations,
        }
    )
    out.update(accuracy(hand, g))
    print(json.dumps(with_versions(out), indent=1))


def accuracy(hand: OpenHand, g: torch.Generator) -> dict:
    """The foundation's accuracy figures: fit round trip and joint regression, 100 poses."""
    from gshoi.hand.regress import build_joint_regressor, regress_keypoints

    pose = random_pose(hand, 100, g)
    trans = 0.1 * torch.randn(100, 3, generator=g)
    out = hand(pose, trans, with_vertices=True)
    fit = fit_pose(hand, out.keypoints.unsqueeze(1))
    fitted = regress_keypoints(hand.regressor, out.vertices)
    E_paper = build_joint_regressor(hand.rest_vertices().numpy(), hand.parts, method="paper")
    paper = regress_keypoints(torch.as_tensor(E_paper, dtype=torch.float32), out.vertices)
    return {
        "fit_roundtrip_100_mean_mm": float(fit.keypoint_error.mean()) * 1e3,
        "fit_roundtrip_100_max_mm": float(fit.keypoint_error.max()) * 1e3,
        "regressor_fitted_mean_mm": float((fitted - out.keypoints).norm(dim=-1).mean()) * 1e3,
        "regressor_paper_rule_mean_mm": float((paper - out.keypoints).norm(dim=-1).mean()) * 1e3,
    }


if __name__ == "__main__":
    main()
