"""A grasp's frame sequence: approach and close, then a hold with smooth small motion.

Frames ``0 … A`` (A ≈ 37 % of the frames, 14 of 40) approach: the wrist slides in along the
grasp's surface normal from ``backoff`` away (eased; it arrives at ~70 % of the phase) while
the fingers close from a partly opened version of the grasp (angles × ``open_scale``), with a
lag so they finish closing once the palm is in place. The remaining frames hold: a smooth
low-frequency drift of the wrist (tangential and outward only), a small wrist rotation and
small finger-flexion wiggles that only ever open a finger, so the hold never pushes deeper
into the object. Every frame is checked for skin penetration; if a hold frame exceeds the
budget the motion is scaled down (in the end to a still hold), and if an approach frame
penetrates the candidate is dropped.
"""

from __future__ import annotations

import numpy as np
import torch

from gshoi.geometry import axis_angle_to_matrix, matrix_to_axis_angle

APPROACH_FRACTION = 0.37
HOLD_DRIFT_M = 1.0e-3  # amplitude of the wrist drift
HOLD_ROT_RAD = np.radians(0.4)
HOLD_FLEX_RAD = 0.006
MAX_PEN_MM = 1.0


def _ease(u: np.ndarray) -> np.ndarray:
    """Smootherstep 0 → 1 (zero velocity and acceleration at both ends)."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6 * u - 15) + 10)


def _curve(rng: np.random.Generator, t: np.ndarray, dims: int) -> np.ndarray:
    """[T, dims] smooth curves in [-1, 1], starting at 0 with zero slope (two low-frequency sines)."""
    out = np.zeros((len(t), dims))
    for d in range(dims):
        for f, a in ((rng.uniform(0.3, 0.7), 0.7), (rng.uniform(0.8, 1.5), 0.3)):
            ph = rng.uniform(0, 2 * np.pi)
            out[:, d] += a * (np.sin(2 * np.pi * f * t + ph) - np.sin(ph) - 2 * np.pi * f * t * np.cos(ph))
    ramp = _ease(t / max(t[-1], 1e-9) * 3.0)  # fade in over the first third of the hold
    out = out * ramp[:, None]
    return out / max(float(np.abs(out).max()), 1e-9)


def make_sequence(g, pose, trans, normal, rng: np.random.Generator, *, frames: int = 40, fps: float = 30.0):
    """pose [16,3], trans [3]: the grasp; normal [3] the approach direction (outward).

    Returns (pose [F,16,3], trans [F,3], stats) or None when an approach frame penetrates.
    ``g`` is the synthesis state (:class:`gshoi.data.grasps._Grasper`: skin, sdf, limits).
    """
    F = int(frames)
    A = max(2, round(APPROACH_FRACTION * F))
    n = np.asarray(normal, np.float64)
    euler_g = g.hand.pose_to_euler(pose).double()  # [15, 3]
    go = pose[0].double()
    backoff = float(rng.uniform(0.03, 0.06))
    open_scale = float(rng.uniform(0.2, 0.5))
    u = np.arange(A + 1) / A
    s_t = _ease(u / 0.7)
    s_f = _ease((u - 0.2) / 0.8)
    trans_g = trans.double().numpy()
    appr_trans = trans_g[None] + (1 - s_t)[:, None] * backoff * n[None]
    e_open = euler_g * open_scale
    appr_euler = torch.stack([e_open + float(s) * (euler_g - e_open) for s in s_f])
    appr_pose = torch.stack([g.pose_of(e, go) for e in appr_euler])
    V, _ = g.skin(appr_pose, torch.as_tensor(appr_trans))
    s = g.sdf.distance(V[:-1].reshape(-1, 3))  # the last approach frame is the grasp itself
    appr_pen = float(max(0.0, -s.min()) * 1e3)
    if appr_pen > MAX_PEN_MM:
        return None
    H = F - A - 1  # hold frames after the grasp frame
    t = np.arange(1, H + 1) / fps
    tang = np.linalg.svd(np.eye(3) - np.outer(n, n))[0][:, :2]  # [3, 2] tangent basis
    c_tr = _curve(rng, t, 3)
    c_rot = _curve(rng, t, 3)
    c_flex = _curve(rng, t, 15)
    R0 = axis_angle_to_matrix(go[None])[0]
    scale, hold_pen = 1.0, 0.0
    for _ in range(4):
        dtr = HOLD_DRIFT_M * scale * (c_tr[:, :2] @ tang.T + np.abs(c_tr[:, 2:]) * n[None] * 0.25)
        rv = torch.as_tensor(HOLD_ROT_RAD * scale * c_rot)
        go_h = matrix_to_axis_angle(axis_angle_to_matrix(rv) @ R0)
        flex = torch.zeros(H, 15, 3, dtype=torch.float64)
        flex[..., 2] = -HOLD_FLEX_RAD * scale * torch.as_tensor(np.abs(c_flex))  # only ever opens
        e_h = g.clamp(euler_g[None] + flex)
        hold_pose = torch.stack([g.pose_of(e_h[i], go_h[i]) for i in range(H)])
        hold_trans = trans_g[None] + dtr
        V, _ = g.skin(hold_pose, torch.as_tensor(hold_trans))
        s = g.sdf.distance(V.reshape(-1, 3))
        hold_pen = float(max(0.0, -s.min()) * 1e3)
        if hold_pen <= MAX_PEN_MM:
            break
        scale *= 0.5
    else:
        hold_pose = pose[None].expand(H, -1, -1).clone()
        hold_trans = np.repeat(trans_g[None], H, 0)
        scale = 0.0
    seq_pose = torch.cat([appr_pose, hold_pose.float()], 0)
    seq_trans = torch.as_tensor(np.concatenate([appr_trans, hold_trans], 0), dtype=torch.float32)
    stats = {
        "approach_frames": A,
        "backoff_mm": 1e3 * backoff,
        "approach_penetration_mm": appr_pen,
        "hold_penetration_mm": hold_pen,
        "hold_motion_scale": scale,
    }
    return seq_pose, seq_trans, stats
