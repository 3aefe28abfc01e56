"""Tracker benchmark: prints one JSON object.

    python bench/hardware_trackers.py [--frames N] [--ik-frames N]

* Leap v6 JSON frames parsed per second (``parse_leap_message``: JSON decode, checks,
  Leap → gshoi keypoints), one hand per frame and two hands per frame, and the whole
  per-message reader step (parse + counters + publish);
* LucidGloves lines parsed per second (alpha encoding with splay) and lines turned into
  keypoints per second (parse + calibration + coupling model + OpenHand FK);
* tracker IK Hz: ``fit_pose`` on the OpenHand, one frame at a time, each warm-started from
  the previous solution, on noisy synthetic tracker frames, with its keypoint error; and
  the windowed variant ``gshoi tracker probe --fit`` uses (16 frames, smoothness on).
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from gshoi.hand import OpenHand
from gshoi.hand.fit import fit_pose
from gshoi.versions import with_versions
from hardware.emulators.glove import GloveEmulator, sine_script
from hardware.emulators.leap_ws_server import leap_frame_json
from hardware.trackers.leap_ws import LeapWsTracker, parse_leap_message
from hardware.trackers.lucidgloves import LucidGlovesTracker, parse_glove_line
from hardware.trackers.probe import fit_track
from hardware.trackers.synthetic import SyntheticMotion, TrackerNoise


def _rate(fn, items, min_s: float = 0.5) -> float:
    """Items per second of fn over items (repeated until min_s has passed)."""
    n, t0 = 0, time.perf_counter()
    while True:
        for it in items:
            fn(it)
        n += len(items)
        dt = time.perf_counter() - t0
        if dt >= min_s:
            return n / dt


def bench_leap(n_frames: int) -> dict:
    kp = SyntheticMotion(0).sample(np.arange(n_frames) / 110.0)["keypoints"]
    one = [leap_frame_json(i + 1, i * 9091, [(kp[i], "right", 1)]) for i in range(n_frames)]
    mirrored = kp * np.array([-1.0, 1.0, 1.0])
    two = [
        leap_frame_json(i + 1, i * 9091, [(kp[i], "right", 1), (mirrored[i], "left", 2)])
        for i in range(n_frames)
    ]
    tracker = LeapWsTracker()
    out = {
        "leap_frame_bytes": len(one[0]),
        "leap_json_frames_per_s": _rate(parse_leap_message, one),
        "leap_json_frames_per_s_two_hands": _rate(parse_leap_message, two),
        "leap_reader_messages_per_s": _rate(tracker.handle_message, one),
    }
    assert tracker.stats()["malformed"] == 0
    return out


def bench_glove(n_lines: int) -> dict:
    emu = GloveEmulator(sine_script(1.0), rate=100.0)
    lines = [emu.encode(emu.script(i / 100.0)) for i in range(n_lines)]
    tracker = LucidGlovesTracker("/dev/null-bench")  # not connected: only the per-line step
    out = {
        "glove_line_bytes": len(lines[0]),
        "glove_lines_per_s": _rate(lambda ln: parse_glove_line(ln, 1023), lines),
        "glove_lines_to_keypoints_per_s": _rate(tracker.handle_line, lines[:200]),
    }
    assert tracker.stats()["malformed"] == 0
    return out


def bench_ik(n_frames: int, iterations: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    hand = OpenHand()
    motion = SyntheticMotion(1)
    gt = motion.sample(np.arange(n_frames) / 60.0)["keypoints"]
    noise, state, rng = TrackerNoise(drop_prob=0.0), {}, np.random.default_rng(1)
    noisy = np.stack([noise(g, 1 / 60, state, rng) for g in gt])
    y = torch.as_tensor(noisy, dtype=torch.float32)
    first = fit_pose(hand, y[:1], iterations=60)  # cold start of the stream (not timed)
    pose, trans = first.pose, first.trans
    fitted = []
    t0 = time.perf_counter()
    for f in range(1, n_frames):
        res = fit_pose(hand, y[f : f + 1], init_pose=pose, init_trans=trans, iterations=iterations)
        pose, trans = res.pose, res.trans
        fitted.append(res.keypoint_error)
    dt = time.perf_counter() - t0
    err_tracker = float(torch.cat(fitted).mean()) * 1e3
    t1 = time.perf_counter()
    win = fit_track(hand, noisy, window=16, smooth_weight=0.01, iterations=20, threads=threads)
    dtw = time.perf_counter() - t1
    return {
        f"ik_threads{threads}_stream_hz": (n_frames - 1) / dt,
        f"ik_threads{threads}_stream_iterations": iterations,
        f"ik_threads{threads}_stream_error_to_tracker_mm": err_tracker,
        f"ik_threads{threads}_window16_frames_per_s": n_frames / dtw,
        f"ik_threads{threads}_window16_error_to_tracker_mm": float(win.error.mean()) * 1e3,
        f"ik_threads{threads}_window16_error_to_truth_mm": float(
            np.linalg.norm(win.keypoints - gt, axis=-1).mean()
        )
        * 1e3,
    }


def run(frames: int = 300, ik_frames: int = 120, ik_iterations: int = 5) -> dict:
    out: dict = {
        "bench": "hardware_trackers",
        "machine": platform.machine(),
        "python": platform.python_version(),
    }
    out.update(bench_leap(frames))
    out.update(bench_glove(frames))
    threads0 = torch.get_num_threads()
    for th in sorted({1, max(1, threads0)}):
        # Multi-threaded tiny solves are slow on a busy machine: fewer frames keep the run short.
        out.update(bench_ik(ik_frames if th == 1 else max(8, ik_frames // 6), ik_iterations, th))
    torch.set_num_threads(threads0)
    out["tracker_ik_hz"] = out["ik_threads1_stream_hz"]
    return {k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--ik-frames", type=int, default=120)
    ap.add_argument("--ik-iterations", type=int, default=5)
    a = ap.parse_args()
    print(json.dumps(with_versions(run(a.frames, a.ik_frames, a.ik_iterations))))
