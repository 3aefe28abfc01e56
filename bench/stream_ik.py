"""Streaming IK benchmark: prints one JSON object.

    python bench/stream_ik.py [--frames N] [--fit-frames N] [--repeat R] [--no-compile] [--speed-only]

* frames/s of :class:`gshoi.hand.stream_ik.StreamingIK` on one thread (the kernel is serial;
  torch is set to 1 thread too), median of ``--repeat`` passes over a tracker-noise track,
  and per-frame latency percentiles;
* the first call's compile time in a fresh numba cache, and the load time from that cache,
  each in its own subprocess;
* accuracy against ``fit_pose`` on the same inputs: mean / max keypoint error to the input
  keypoints ("fit", what both minimise) and to the noise-free truth ("truth"), for fit_pose
  warm-started per frame and fit_pose on the whole track, on (1) synthetic motion at 120 Hz
  with ``TrackerNoise`` (jitter, finger bias, wrong bone lengths, 2 mm keypoint noise,
  dropped frames held), right and left hands, (2) the bundled demo track (paper noise) and
  the demo's truth with tracker noise, (3) 100 clean in-limit random poses (FK → IK → FK);
* the speed ratio to warm-started ``fit_pose`` in this process (default 60 iterations with
  its early stop, and 5 iterations as in bench/hardware_trackers.py);
* why numba: µs per Levenberg-Marquardt iteration of a vectorised numpy implementation of
  the same iteration against the compiled kernel.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

from gshoi.data.noise import TrackerNoise, apply_noise
from gshoi.data.track import PoseTrack
from gshoi.hand import OpenHand, fit_pose
from gshoi.hand.stream_ik import StreamingIK
from gshoi.versions import with_versions

DEMO = os.path.join(os.path.dirname(__file__), "..", "gshoi", "assets", "demo")


def synthetic_track(hand: OpenHand, frames: int, fps: float, seed: int) -> PoseTrack:
    """Smooth motion: random in-limit finger keyframes every ~0.6 s (smoothstep blends), the
    global orientation and position wandering on slow sinusoids."""
    rng = np.random.default_rng(seed)
    lim = hand.limits.double().numpy()
    n_key = int(frames / fps / 0.6) + 2
    keys = lim[..., 0] + (lim[..., 1] - lim[..., 0]) * rng.random((n_key, 15, 3))
    keys[::3] *= 0.2  # every third keyframe is a nearly open hand
    s = np.arange(frames) / fps / 0.6
    i = np.floor(s).astype(int)
    u = (s - i)[:, None, None]
    u = u * u * (3 - 2 * u)
    euler = (1 - u) * keys[i] + u * keys[i + 1]
    t = np.arange(frames)[:, None] / fps
    f, ph = rng.uniform(0.1, 0.4, (2, 3)), rng.uniform(0, 2 * np.pi, (2, 3))
    go = np.array([0.3, -1.2, 0.4]) + 0.5 * np.sin(2 * np.pi * f[0] * t + ph[0])
    trans = np.array([0.0, 0.2, 0.1]) + 0.05 * np.sin(2 * np.pi * f[1] * t + ph[1])
    pose = hand.euler_to_pose(torch.from_numpy(euler).float(), torch.from_numpy(go).float())
    return PoseTrack.from_pose(hand, pose, torch.from_numpy(trans).float(), fps=fps, side=hand.side)


def stream(ik: StreamingIK, y: np.ndarray, conf: np.ndarray | None = None) -> tuple[np.ndarray, list]:
    """Run the solver over a track: (fitted keypoints [F, 21, 3], results)."""
    ik.reset()
    res = [ik.step(y[f], None if conf is None else conf[f]) for f in range(len(y))]
    return np.stack([r.keypoints for r in res]), res


def fit_warm(hand: OpenHand, y: np.ndarray, iterations: int = 60) -> tuple[np.ndarray, float]:
    """fit_pose one frame at a time, each warm-started from the previous one: (keypoints, s)."""
    yt = torch.as_tensor(y, dtype=torch.float32)
    first = fit_pose(hand, yt[:1])
    pose, trans, out = first.pose, first.trans, [first]
    t0 = time.perf_counter()
    for f in range(1, len(yt)):
        r = fit_pose(hand, yt[f : f + 1], init_pose=pose, init_trans=trans, iterations=iterations)
        pose, trans = r.pose, r.trans
        out.append(r)
    dt = time.perf_counter() - t0
    with torch.no_grad():
        kp = torch.cat([hand(r.pose, r.trans).keypoints for r in out]).numpy()
    return kp, (len(yt) - 1) / dt


def fit_whole(hand: OpenHand, y: np.ndarray, smooth_weight: float) -> np.ndarray:
    yt = torch.as_tensor(y, dtype=torch.float32)
    r = fit_pose(hand, yt, smooth_weight=smooth_weight)
    with torch.no_grad():
        return hand(r.pose, r.trans).keypoints.numpy()


def errors(kp: np.ndarray, y: np.ndarray, truth: np.ndarray | None) -> dict:
    """Mean and max (over frames of the per-frame mean) keypoint distance, mm."""
    valid = np.isfinite(y).all(-1)
    d = np.where(valid, np.linalg.norm(np.nan_to_num(kp - y), axis=-1), 0.0)
    per = d.sum(-1) / np.maximum(valid.sum(-1), 1)
    per = per[valid.any(-1)]
    out = {"fit_mean_mm": float(per.mean()) * 1e3, "fit_max_mm": float(per.max()) * 1e3}
    if truth is not None:
        dt = np.linalg.norm(kp - truth, axis=-1).mean(-1)
        out.update(truth_mean_mm=float(dt.mean()) * 1e3, truth_max_mm=float(dt.max()) * 1e3)
    return {k: round(v, 3) for k, v in out.items()}


def compare(hand, ik, y, truth, fit_frames: int) -> dict:
    """Streaming IK vs fit_pose (warm per frame; whole track without and with smoothness)."""
    y_fit = y[:fit_frames]
    kp_s, res = stream(ik, y)
    kp_w, hz = fit_warm(hand, y_fit)
    tr = None if truth is None else truth[:fit_frames]
    out = {
        "frames": len(y),
        "stream_ik": errors(kp_s, y, truth),
        "stream_ik_same_frames": errors(kp_s[:fit_frames], y_fit, tr),
        "fit_pose_warm_per_frame": errors(kp_w, y_fit, tr),
        "fit_pose_track": errors(fit_whole(hand, y, 0.0), y, truth),
        "fit_pose_track_smooth0.01": errors(fit_whole(hand, y, 0.01), y, truth),
        "stream_ik_statuses": {s: sum(r.status == s for r in res) for s in ("tracked", "reinit", "held")},
        "stream_ik_mean_iterations": round(float(np.mean([r.iterations for r in res])), 2),
    }
    out["fit_pose_warm_frames"] = len(y_fit)
    out["fit_pose_warm_hz"] = round(hz, 2)
    out["stream_minus_fit_warm_mm"] = round(
        out["stream_ik_same_frames"]["fit_mean_mm"] - out["fit_pose_warm_per_frame"]["fit_mean_mm"], 3
    )
    return out


def tracker_case(side: str, frames: int, fit_frames: int, seed: int) -> dict:
    hand = OpenHand(side=side)
    track = synthetic_track(hand, frames, 120.0, seed)
    noisy = apply_noise(track, TrackerNoise(), seed + 1)
    y = noisy.extras["observed_keypoints"].astype(np.float64)
    return compare(hand, StreamingIK(hand), y, track.keypoints.astype(np.float64), fit_frames)


def demo_cases(fit_frames: int) -> dict:
    hand = OpenHand()
    gt = PoseTrack.load(os.path.join(DEMO, "gt.npz"))
    noisy = PoseTrack.load(os.path.join(DEMO, "noisy.npz"))
    truth = gt.keypoints.astype(np.float64)
    out = {
        "demo_paper_noise": compare(
            hand, StreamingIK(hand), noisy.keypoints.astype(np.float64), truth, fit_frames
        )
    }
    trk = apply_noise(gt, TrackerNoise(), 7)
    y = trk.extras["observed_keypoints"].astype(np.float64)
    out["demo_tracker_noise"] = compare(hand, StreamingIK(hand), y, truth, fit_frames)
    return out


def roundtrip(n: int = 100, seed: int = 1) -> dict:
    out = {}
    for side in ("right", "left"):
        hand = OpenHand(side=side)
        g = torch.Generator().manual_seed(seed)
        lim = hand.limits
        euler = lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(n, 15, 3, generator=g)
        axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
        pose = hand.euler_to_pose(euler, axis * torch.rand(n, 1, generator=g) * np.pi)
        trans = 0.2 * torch.randn(n, 3, generator=g)
        with torch.no_grad():
            target = hand(pose, trans).keypoints
        ik = StreamingIK(hand)
        err = []
        for i in range(n):
            ik.reset()
            err.append(ik.step(target[i].double().numpy()).error_m)
        fit = fit_pose(hand, target.unsqueeze(1)).keypoint_error.squeeze(1).numpy()
        out[side] = {
            "stream_ik_mean_mm": round(float(np.mean(err)) * 1e3, 4),
            "stream_ik_max_mm": round(float(np.max(err)) * 1e3, 4),
            "fit_pose_mean_mm": round(float(fit.mean()) * 1e3, 4),
            "fit_pose_max_mm": round(float(fit.max()) * 1e3, 4),
        }
    return out


def speed(frames: int, repeat: int) -> dict:
    hand = OpenHand()
    track = synthetic_track(hand, frames, 120.0, 11)
    y = apply_noise(track, TrackerNoise(), 12).extras["observed_keypoints"].astype(np.float64)
    ik = StreamingIK(hand)
    ik.warmup()
    rates, lat = [], []
    for _ in range(repeat):
        ik.reset()
        t0 = time.perf_counter()
        for f in range(frames):
            t1 = time.perf_counter()
            ik.step(y[f])
            lat.append(time.perf_counter() - t1)
        rates.append(frames / (time.perf_counter() - t0))
    lat_us = np.array(lat) * 1e6
    return {
        "frames": frames,
        "repeats": repeat,
        "frames_per_s_median": round(statistics.median(rates), 1),
        "frames_per_s_all": [round(r, 1) for r in rates],
        "latency_us_p50": round(float(np.percentile(lat_us, 50)), 1),
        "latency_us_p99": round(float(np.percentile(lat_us, 99)), 1),
        "latency_us_max": round(float(lat_us.max()), 1),
    }


class NumpyIteration:
    """One Levenberg-Marquardt iteration in vectorised numpy (the design numba replaced).

    Forward kinematics vectorised over the five fingers (three levels of joints), the same
    analytic Jacobian scattered into a dense [63, 51] matrix, ``JᵀJ`` by one matmul and
    ``np.linalg.solve``, then the candidate's forward kinematics: the fewest numpy calls this
    problem needs. Timed only, to justify the compiled kernel (``numpy_vs_kernel``).
    """

    LEVELS = (np.array([1, 4, 7, 10, 13]), np.array([2, 5, 8, 11, 14]), np.array([3, 6, 9, 12, 15]))

    def __init__(self, c) -> None:
        self.c = c
        pi = [i for i in range(21) for k in c.chain[i] if k > 0]
        pk = [k for i in range(21) for k in c.chain[i] if k > 0]
        self.pi, self.pk = np.array(pi), np.array(pk)
        self.rows = 3 * self.pi[:, None, None] + np.arange(3)[None, None, :]
        self.cols = (6 + 3 * (self.pk - 1))[:, None, None] + np.arange(3)[None, :, None]

    @staticmethod
    def euler(e: np.ndarray) -> np.ndarray:
        ca, sa, cb, sb = np.cos(e[:, 0]), np.sin(e[:, 0]), np.cos(e[:, 1]), np.sin(e[:, 1])
        cc, sc = np.cos(e[:, 2]), np.sin(e[:, 2])
        m = [cb * cc, -cb * sc, sb, sa * sb * cc + ca * sc, -sa * sb * sc + ca * cc, -sa * cb,
             -ca * sb * cc + sa * sc, ca * sb * sc + sa * cc, ca * cb]  # fmt: skip
        return np.stack(m, -1).reshape(-1, 3, 3)

    def fk(self, R, t, e):
        c, E = self.c, self.euler(e)
        Q, M, T = np.empty((16, 3, 3)), np.empty((16, 3, 3)), np.empty((16, 3))
        Q[0], T[0] = R @ c.A0, c.p0 + t
        par = np.zeros(5, dtype=int)
        for idx in self.LEVELS:
            Qp = Q[par]
            M[idx] = Qp @ c.rel[idx]
            Q[idx] = M[idx] @ E[idx - 1]
            T[idx] = T[par] + np.einsum("nij,nj->ni", Qp, c.off[idx])
            par = idx
        tips = T[c.tip_joint] + np.einsum("nij,nj->ni", Q[c.tip_joint], c.tip_off)
        return np.concatenate([T, tips])[c.kp_src], Q, M, T

    def __call__(self, R, t, e, y, w, mu=1e-3, wl=0.05, wp=1e-4):
        c = self.c
        kp, Q, M, T = self.fk(R, t, e)
        ca, sa = np.cos(e[:, 0])[:, None], np.sin(e[:, 0])[:, None]
        ax = np.empty((16, 3, 3))
        ax[1:, 0], ax[1:, 1], ax[1:, 2] = M[1:, :, 0], M[1:, :, 1] * ca + M[1:, :, 2] * sa, Q[1:, :, 2]
        J = np.zeros((63, 51))
        v = kp - T[0]
        z = np.zeros(21)
        J[:, :3] = np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1), np.stack([v[:, 2], z, -v[:, 0]], -1),
                             np.stack([-v[:, 1], v[:, 0], z], -1)], -1).reshape(63, 3)  # fmt: skip
        J[:, 3:6] = np.tile(np.eye(3), (21, 1))
        J[self.rows, self.cols] = np.cross(ax[self.pk], (kp[self.pi] - T[self.pk])[:, None, :])
        Jw = J * np.repeat(w, 3)[:, None]
        H, g = Jw.T @ J, -(Jw.T @ (kp - y).reshape(-1))
        ef, lo, hi = e.reshape(-1), c.lo.reshape(-1), c.hi.reshape(-1)
        out = (ef < lo) | (ef > hi)
        g[6:] += wl * wl * (np.where(ef < lo, lo - ef, 0) - np.where(ef > hi, ef - hi, 0)) - wp * wp * ef
        d = np.diag_indices(51)
        H[d] = (H[d] + np.concatenate([np.zeros(6), wl * wl * out + wp * wp])) * (1 + mu)
        step = np.linalg.solve(H, g)
        th = np.linalg.norm(step[:3])
        k = step[:3] / max(th, 1e-12)
        Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        Rn = (np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx) @ R
        kpn = self.fk(Rn, t + step[3:6], e + step[6:].reshape(15, 3))[0]
        return Rn, float((w[:, None] * (kpn - y) ** 2).sum())


def numpy_vs_kernel(repeat: int) -> dict:
    """µs per Levenberg-Marquardt iteration: vectorised numpy vs the numba kernel (medians)."""
    from gshoi.hand import _stream_ik_numba as K
    from gshoi.hand.stream_ik import hand_constants

    hand = OpenHand()
    c = hand_constants(hand)
    g = torch.Generator().manual_seed(2)
    lim = hand.limits.double()
    e = (
        lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(15, 3, generator=g, dtype=torch.float64)
    ).numpy()
    R, t, w = np.eye(3), np.zeros(3), np.ones(21)
    y = NumpyIteration(c).fk(R, t, e)[0] + 0.003
    it = NumpyIteration(c)
    e0 = np.zeros((15, 3))

    def numpy_us(n=300):
        t0 = time.perf_counter()
        for _ in range(n):
            it(R, t, e0, y, w)
        return (time.perf_counter() - t0) / n * 1e6

    kp, pose = np.empty((21, 3)), np.empty((16, 3))

    def kernel_us(iters, n=2000):  # tol = 0, rtol < 0: every trial runs
        t0 = time.perf_counter()
        for _ in range(n):
            K.solve_frame(R.copy(), t.copy(), e0.copy(), y, w, R, t, e0, 0.01, 0.05, 1e-4, c.lo, c.hi,
                          iters, 0.0, -1.0, 1e-3, *c.kernel_args(), kp, pose)  # fmt: skip
        return (time.perf_counter() - t0) / n * 1e6

    kernel_us(1, 10)
    np_t = statistics.median(numpy_us() for _ in range(repeat))
    k1 = statistics.median(kernel_us(1) for _ in range(repeat))
    k5 = statistics.median(kernel_us(5) for _ in range(repeat))
    return {
        "numpy_us_per_iteration": round(np_t, 1),
        "kernel_us_per_iteration": round((k5 - k1) / 4, 2),
        "kernel_us_call_with_1_iteration": round(k1, 2),
    }


_COMPILE_SNIPPET = (
    "import time; t0 = time.perf_counter(); from gshoi.hand import OpenHand; "
    "from gshoi.hand.stream_ik import StreamingIK; ik = StreamingIK(OpenHand()); "
    "print(ik.warmup())"
)


def compile_times() -> dict:
    """First-call time with an empty numba cache, then with that cache (fresh processes)."""
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        t = []
        for _ in range(2):
            r = subprocess.run(
                [sys.executable, "-c", _COMPILE_SNIPPET], env=env, capture_output=True, text=True
            )
            if r.returncode != 0:
                return {"error": r.stderr[-500:]}
            t.append(float(r.stdout.strip().splitlines()[-1]))
    return {"first_call_compile_s": round(t[0], 3), "first_call_from_cache_s": round(t[1], 3)}


def fit_speed(frames: int, repeat: int) -> dict:
    """Warm-started per-frame fit_pose in this process, on the same kind of track."""
    hand = OpenHand()
    track = synthetic_track(hand, frames + 1, 120.0, 11)
    y = apply_noise(track, TrackerNoise(), 12).extras["observed_keypoints"].astype(np.float64)
    out = {}
    for its in (60, 5):
        out[f"fit_pose_warm_iter{its}_hz_median"] = round(
            statistics.median(fit_warm(hand, y, its)[1] for _ in range(repeat)), 2
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=600, help="frames of the speed and accuracy tracks")
    ap.add_argument("--fit-frames", type=int, default=120, help="frames fit_pose solves one by one")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--no-compile", action="store_true", help="skip the compile-time subprocesses")
    ap.add_argument("--speed-only", action="store_true", help="skip the accuracy comparisons")
    args = ap.parse_args()
    torch.set_num_threads(1)
    load0 = os.getloadavg()
    out: dict = {"bench": "stream_ik", "machine": platform.machine(), "cpus": os.cpu_count(), "threads": 1}
    out["load_average_start"] = [round(v, 2) for v in load0]
    if not args.no_compile:
        out["compile"] = compile_times()
    out["speed"] = speed(args.frames, args.repeat)
    out["numpy_vs_kernel"] = numpy_vs_kernel(args.repeat)
    out["fit_pose_speed"] = fit_speed(min(args.fit_frames, 40), 3)
    out["speed_ratio_vs_fit_pose_warm_iter60"] = round(
        out["speed"]["frames_per_s_median"] / out["fit_pose_speed"]["fit_pose_warm_iter60_hz_median"], 1
    )
    out["speed_ratio_vs_fit_pose_warm_iter5"] = round(
        out["speed"]["frames_per_s_median"] / out["fit_pose_speed"]["fit_pose_warm_iter5_hz_median"], 1
    )
    out["load_average_after_speed"] = [round(v, 2) for v in os.getloadavg()]
    if args.speed_only:
        print(json.dumps(with_versions(out), indent=1))
        return
    acc = {f"tracker_120hz_{s}": tracker_case(s, args.frames, args.fit_frames, 3) for s in ("right", "left")}
    acc.update(demo_cases(args.fit_frames))
    out["accuracy"] = acc
    out["roundtrip_100_random_in_limit"] = roundtrip()
    out["load_average_end"] = [round(v, 2) for v in os.getloadavg()]
    print(json.dumps(with_versions(out), indent=1))


if __name__ == "__main__":
    main()
