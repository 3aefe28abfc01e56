"""Retargeting benchmark (human keypoints → LEAP hand joints): prints one JSON object.

    python bench/hardware_retarget.py [--frames F] [--cold C] [--seed S]

* ``retarget_hz``: single frames, warm-started, over a smooth synthetic human motion (the
  built-in hand cycling through the named poses while the wrist turns and drifts), with
  mean / p50 / p95 wall-clock per-frame times, the process CPU time per frame (what the
  frame costs when the machine is not shared: ``retarget_hz_cpu``) and LM iterations;
* ``cold_start_ms``: :meth:`LeapRetargeter.reset` then one frame (the multi-seed solve);
* ``roundtrip_mm``: fingertip error of the round trip random in-limit robot joints →
  fingertips → human keypoints → retarget, so that speed is never bought with accuracy.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from gshoi.hand import OpenHand
from gshoi.hand.poses import named_euler
from gshoi.hand.topology import KEYPOINT_NAMES
from gshoi.versions import with_versions
from hardware.retarget import LeapRetargeter, RetargetConfig, _human_rest_keypoints
from hardware.robots.leap_hand import LEAP_LIMITS

_CYCLE = ("open", "fist", "open", "pinch", "grasp", "point", "open")


def smooth_motion(frames: int, seed: int = 0, fps: float = 100.0) -> np.ndarray:
    """[F, 21, 3] keypoints of the built-in hand moving smoothly through the named poses."""
    g = torch.Generator().manual_seed(seed)
    hand = OpenHand()
    poses = torch.stack([named_euler(n, torch.float64) for n in _CYCLE])  # [P, 15, 3]
    t = torch.linspace(0.0, len(_CYCLE) - 1.0, frames, dtype=torch.float64)
    i0 = t.floor().long().clamp(max=len(_CYCLE) - 2)
    w = (1.0 - torch.cos(math.pi * (t - i0))) / 2.0  # eased
    euler = poses[i0] * (1 - w)[:, None, None] + poses[i0 + 1] * w[:, None, None]
    sec = torch.arange(frames, dtype=torch.float64) / fps
    phase = 2 * math.pi * torch.rand(3, generator=g, dtype=torch.float64)
    go = 0.6 * torch.stack(
        [torch.sin(0.7 * sec + phase[0]), torch.sin(0.5 * sec + phase[1]), torch.sin(0.3 * sec + phase[2])],
        -1,
    )
    trans = 0.05 * torch.stack([torch.sin(0.4 * sec), torch.cos(0.3 * sec), torch.sin(0.2 * sec)], -1)
    pose = hand.euler_to_pose(euler.float(), go.float())
    with torch.no_grad():
        kp = hand(pose, trans.float()).keypoints
    return kp.double().numpy()


def human_from_robot(rt: LeapRetargeter, q: np.ndarray, rest: np.ndarray) -> np.ndarray:
    """[21, 3] human keypoints whose retargeting targets equal the robot's own vectors at q:
    palm at the built-in hand's rest (so the palm frame is the identity), each tip at its base
    keypoint + (robot tip − robot base) / scale, and each chain's second vector likewise."""
    pts = rt.robot.link_points(q[None])[0]  # [C, J + 1, 3]
    kp = rest.copy()
    for c, ch in enumerate(rt.robot.spec.chains):
        s = rt.scales[c]
        base_pt, base_kp = ch.retarget_base
        base = np.zeros(3) if base_pt == "palm" else pts[c, 0]
        kp[KEYPOINT_NAMES.index(f"{ch.name}_tip")] = (
            kp[KEYPOINT_NAMES.index(base_kp)] + (pts[c, -1] - base) / s
        )
        if ch.retarget_vector is not None:
            (ra, rb), (ha, hb) = ch.retarget_vector
            a, b = ch.point_index(ra), ch.point_index(rb)
            kp[KEYPOINT_NAMES.index(hb)] = kp[KEYPOINT_NAMES.index(ha)] + (pts[c, b] - pts[c, a]) / s
    return kp


def roundtrip_errors(rt: LeapRetargeter, n: int, seed: int) -> np.ndarray:
    """[n] worst fingertip error (m) of the robot → human → robot round trip, cold starts."""
    rng = np.random.default_rng(seed)
    rest = _human_rest_keypoints()
    lo, hi = LEAP_LIMITS[:, 0], LEAP_LIMITS[:, 1]
    out = np.empty(n)
    for i in range(n):
        q = lo + rng.random(16) * (hi - lo)
        rt.reset()
        q_rt = rt.retarget(human_from_robot(rt, q, rest))
        out[i] = np.linalg.norm(rt.fingertips(q_rt) - rt.fingertips(q), axis=1).max()
    return out


def run(frames: int = 1500, cold: int = 50, roundtrip: int = 100, seed: int = 0) -> dict:
    """Measure and return the benchmark's JSON-able dict."""
    kp = smooth_motion(frames, seed)
    rt = LeapRetargeter()
    rt.retarget(kp[0])  # cold start, not timed here
    times, iters = np.empty(frames - 1), np.empty(frames - 1)
    cpu0 = time.process_time()
    for f in range(1, frames):
        t0 = time.perf_counter()
        rt.retarget(kp[f])
        times[f - 1] = time.perf_counter() - t0
        iters[f - 1] = rt.last_info["iterations"]
    cpu = (time.process_time() - cpu0) / (frames - 1)
    cold_t, cold_it = np.empty(cold), np.empty(cold)
    for i in range(cold):
        rt.reset()
        t0 = time.perf_counter()
        rt.retarget(kp[(i * 37) % frames])
        cold_t[i] = time.perf_counter() - t0
        cold_it[i] = rt.last_info["iterations"]
    # Pair (pinch) terms off: their targets are the human's own thumb → tip vectors, which no
    # placement of human keypoints makes agree with the per-finger tip targets.
    rt_cfg = LeapRetargeter(RetargetConfig(pinch_distance=0.0, pair_weight=0.0, filter_alpha=1.0))
    err = roundtrip_errors(rt_cfg, roundtrip, seed + 1) * 1e3
    ms = times * 1e3
    return {
        "bench": "hardware_retarget",
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) or "run()",
        "torch_threads": torch.get_num_threads(),
        "machine": platform.machine(),
        "frames": frames,
        "retarget_hz": float(1.0 / times.mean()),
        "retarget_ms_mean": float(ms.mean()),
        "retarget_ms_p50": float(np.percentile(ms, 50)),
        "retarget_ms_p95": float(np.percentile(ms, 95)),
        "retarget_cpu_ms_mean": float(cpu * 1e3),
        "retarget_hz_cpu": float(1.0 / cpu),
        "retarget_iterations_mean": float(iters.mean()),
        "cold_start_ms_mean": float(cold_t.mean() * 1e3),
        "cold_start_ms_p95": float(np.percentile(cold_t, 95) * 1e3),
        "cold_start_iterations_mean": float(cold_it.mean()),
        "roundtrip_samples": roundtrip,
        "roundtrip_mm_median": float(np.median(err)),
        "roundtrip_mm_p95": float(np.percentile(err, 95)),
        "roundtrip_mm_max": float(err.max()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1500)
    ap.add_argument("--cold", type=int, default=50)
    ap.add_argument("--roundtrip", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(json.dumps(with_versions(run(args.frames, args.cold, args.roundtrip, args.seed))))


if __name__ == "__main__":
    main()
