"""``gshoi tracker probe``: read a tracker for a few seconds, report, save a PoseTrack.

The saved track's ``keypoints`` are the tracker's own keypoints (metres, gshoi frame,
before any fitting). Its pose fields are, with ``fit=True``, the streaming IK's solution
(:class:`gshoi.hand.stream_ik.StreamingIK`, as in the teleop loop; ``pose_source`` "stream_ik"),
or with ``fit_method="fit_pose"`` the :func:`fit_pose` result on the OpenHand: frames fitted
in windows of ``fit_window`` with the smoothness term on, each window warm-started from the
previous window's last solution. Without fitting,
the pose is only the rigid palm alignment (Kabsch on the palm keypoints, fingers flat),
marked by ``extras["pose_source"] = "palm_rigid"``.

Extras: ``timestamps [F]`` (s, from the first frame), ``confidence [F, 21]``,
``tracker_keypoints [F, 21, 3]`` (a copy of ``keypoints``, so that a replay of a fitted
track still plays the raw tracker data), ``fitted_keypoints [F, 21, 3]`` and
``fit_error_m [F]`` when fitted, ``pose_source``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from gshoi.errors import GshoiError
from hardware.trackers.base import HandFrame
from hardware.trackers.factory import open_tracker

log = logging.getLogger(__name__)


@dataclass
class TrackFit:
    pose: np.ndarray  # [F, 16, 3]
    trans: np.ndarray  # [F, 3]
    keypoints: np.ndarray  # [F, 21, 3] of the fitted pose
    error: np.ndarray  # [F] mean keypoint distance (m)


def fit_track(
    hand,
    keypoints: np.ndarray,
    confidence: np.ndarray | None = None,
    *,
    window: int = 16,
    smooth_weight: float = 0.01,
    iterations: int = 20,
    threads: int | None = 1,
) -> TrackFit:
    """Fit a track window by window with warm starts. keypoints: [F, 21, 3]; confidence: [F, 21].

    ``threads``: torch threads during the fit (restored afterwards). These solves are small;
    one thread was ~10× faster than two on a loaded 2-core machine (no oversubscription).
    """
    previous = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        return _fit_track(hand, keypoints, confidence, window, smooth_weight, iterations)
    finally:
        torch.set_num_threads(previous)


def _fit_track(hand, keypoints, confidence, window: int, smooth_weight: float, iterations: int) -> TrackFit:
    from gshoi.hand.fit import fit_pose

    kp = torch.as_tensor(np.asarray(keypoints), dtype=torch.float32)
    conf = None if confidence is None else torch.as_tensor(np.asarray(confidence), dtype=torch.float32)
    F = len(kp)
    poses, transes, errs = [], [], []
    prev_pose = prev_trans = None
    for s in range(0, F, max(1, int(window))):
        chunk = kp[s : s + window]
        n = len(chunk)
        init_pose = None if prev_pose is None else prev_pose.expand(n, 16, 3).clone()
        init_trans = None if prev_trans is None else prev_trans.expand(n, 3).clone()
        res = fit_pose(
            hand,
            chunk,
            confidence=None if conf is None else conf[s : s + window],
            init_pose=init_pose,
            init_trans=init_trans,
            smooth_weight=smooth_weight if n > 1 else 0.0,
            iterations=iterations,
        )
        poses.append(res.pose)
        transes.append(res.trans)
        errs.append(res.keypoint_error)
        prev_pose, prev_trans = res.pose[-1:], res.trans[-1:]
    pose = torch.cat(poses)
    trans = torch.cat(transes)
    with torch.no_grad():
        fitted = hand.forward(pose, trans).keypoints
    return TrackFit(pose.numpy(), trans.numpy(), fitted.numpy(), torch.cat(errs).numpy())


def stream_fit_track(hand, keypoints: np.ndarray, confidence: np.ndarray | None = None) -> TrackFit:
    """Fit a track frame by frame with :class:`gshoi.hand.stream_ik.StreamingIK` (the teleop
    loop's IK: warm-started, thousands of frames/s, within ~1 mm of fit_pose). A frame it could
    not solve holds the previous solution, as in the loop."""
    from gshoi.hand.stream_ik import StreamingIK

    ik = StreamingIK(hand)
    conf = [None] * len(keypoints) if confidence is None else confidence
    res = [ik.step(k, c) for k, c in zip(np.asarray(keypoints), conf, strict=True)]
    kp_in = np.asarray(keypoints, dtype=np.float64)
    fitted = np.stack([r.keypoints for r in res])
    err = np.nanmean(np.linalg.norm(fitted - kp_in, axis=-1), axis=-1)
    return TrackFit(
        np.stack([r.pose for r in res]).astype(np.float32),
        np.stack([r.trans for r in res]).astype(np.float32),
        fitted.astype(np.float32),
        err.astype(np.float32),
    )


def rigid_palm_pose(hand, keypoints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global orientation + translation from the palm keypoints, fingers flat: ([F,16,3], [F,3])."""
    from gshoi import geometry as geo
    from gshoi.hand.fit import PALM_KEYPOINTS, kabsch

    kp = torch.as_tensor(np.asarray(keypoints), dtype=torch.float32)
    palm = list(PALM_KEYPOINTS)
    src = hand.rest_keypoints()[palm].unsqueeze(0).expand(len(kp), -1, -1)
    R, t = kabsch(src, kp[:, palm])
    pose = torch.zeros(len(kp), 16, 3)
    pose[:, 0] = geo.matrix_to_axis_angle(R)
    return pose.numpy(), t.numpy()  # OpenHand's wrist rests at the origin: t is the wrist


def collect(
    spec: str, seconds: float, *, side: str = "right", **overrides: Any
) -> tuple[list[HandFrame], dict]:
    """Connect, read for ``seconds``, return (frames of ``side``, final stats)."""
    frames: list[HandFrame] = []
    with open_tracker(spec, **overrides) as tracker:
        end = time.monotonic() + float(seconds)
        while time.monotonic() < end:
            time.sleep(min(0.05, max(0.0, end - time.monotonic())))
            frames.extend(tracker.drain(side))
        frames.extend(tracker.drain(side))
        stats = tracker.stats()
    return frames, stats


def _frame_rate(frames: list[HandFrame], host_times: np.ndarray) -> float:
    """The device's clock when it sends one (median step), else frames over host time."""
    dev = [f.device_time for f in frames]
    if len(frames) > 1 and all(d is not None for d in dev):
        step = np.median(np.diff(np.asarray(dev, dtype=np.float64)))
        if step > 0:
            return float(1.0 / step)
    span = float(host_times[-1] - host_times[0]) if len(host_times) > 1 else 0.0
    return (len(frames) - 1) / span if span > 0 else 30.0


def frames_to_track(
    frames: list[HandFrame],
    *,
    side: str = "right",
    fit: bool = False,
    fit_window: int = 16,
    smooth_weight: float = 0.01,
    iterations: int = 20,
    fit_method: str = "stream",
):
    """Frames → a PoseTrack (see the module docstring). ``fit_method``: "stream" (StreamingIK,
    the default) or "fit_pose" (windowed fit_pose)."""
    from gshoi.data.track import PoseTrack
    from gshoi.hand.openhand import OpenHand

    if not frames:
        raise GshoiError("no frames to save")
    kp = np.stack([f.keypoints for f in frames]).astype(np.float32)
    conf = np.stack([f.confidence_array() for f in frames]).astype(np.float32)
    ts = np.array([f.timestamp for f in frames], dtype=np.float64)
    ts -= ts[0]
    fps = _frame_rate(frames, ts)
    hand = OpenHand(side=side)
    extras: dict[str, np.ndarray] = {
        "timestamps": ts,
        "confidence": conf,
        "tracker_keypoints": kp.copy(),
    }
    if fit:
        if fit_method == "stream":
            res = stream_fit_track(hand, kp, conf)
        elif fit_method == "fit_pose":
            res = fit_track(
                hand, kp, conf, window=fit_window, smooth_weight=smooth_weight, iterations=iterations
            )
        else:
            raise GshoiError(f"fit method must be 'stream' or 'fit_pose', got {fit_method!r}")
        pose, trans = res.pose, res.trans
        extras["fitted_keypoints"] = res.keypoints.astype(np.float32)
        extras["fit_error_m"] = res.error.astype(np.float32)
        extras["pose_source"] = np.array("stream_ik" if fit_method == "stream" else "fit_pose")
    else:
        pose, trans = rigid_palm_pose(hand, kp)
        extras["pose_source"] = np.array("palm_rigid")
    return PoseTrack(
        global_orient=pose[:, 0],
        finger_pose=pose[:, 1:],
        trans=trans,
        shape=np.zeros(hand.shape_dim, dtype=np.float32),
        keypoints=kp,
        hand_model="openhand",
        object_id="",
        fps=fps,
        side=side,
        extras=extras,
    )


def probe(
    spec: str,
    seconds: float = 2.0,
    *,
    side: str = "right",
    fit: bool = False,
    fit_window: int = 16,
    smooth_weight: float = 0.01,
    iterations: int = 20,
    fit_method: str = "stream",
    **overrides: Any,
) -> tuple[dict, Any]:
    """Read a tracker and build its track: → (report dict, PoseTrack or None if no frames)."""
    if not seconds > 0:
        raise GshoiError(f"--seconds must be positive, got {seconds}")
    frames, stats = collect(spec, seconds, side=side, **overrides)
    report: dict[str, Any] = {"tracker": spec, "seconds": float(seconds), "side": side, "stats": stats}
    report["frames_saved"] = len(frames)
    if not frames:
        # what to change, when the tracker knows (e.g. a glove's values above the range it expects)
        report["hint"] = stats.get("hint") or (
            f"{stats.get('messages', 0)} messages were received but none gave a {side} hand frame"
            if stats.get("messages")
            else "nothing was received: is the device connected and sending?"
        )
        return report, None
    t0 = time.perf_counter()
    track = frames_to_track(
        frames,
        side=side,
        fit=fit,
        fit_window=fit_window,
        smooth_weight=smooth_weight,
        iterations=iterations,
        fit_method=fit_method,
    )
    report["track_fps"] = round(track.fps, 2)
    if fit:
        err = track.extras["fit_error_m"]
        report["fit"] = {
            "seconds": round(time.perf_counter() - t0, 3),
            "mean_error_mm": round(float(err.mean()) * 1e3, 3),
            "max_error_mm": round(float(err.max()) * 1e3, 3),
            "frames_per_s": round(len(frames) / max(time.perf_counter() - t0, 1e-9), 1),
        }
    return report, track
