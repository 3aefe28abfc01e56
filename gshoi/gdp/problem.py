"""What both GDP methods share: settings, result, the per-call problem (float64), setup and stats.

The algorithm itself is described in :mod:`gshoi.gdp.walk`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import Tensor

from gshoi.errors import GshoiError, ShapeError
from gshoi.gdp.cameras import (
    FINGER_JOINT_IDS,
    FINGER_KEYPOINT_IDS,
    CameraSettings,
    FingerChain,
    chain_pene_depth,
)
from gshoi.hand.topology import FINGERS, NUM_JOINTS

__all__ = ["CAPS", "METHODS", "GDPConfig", "GDPResult", "Problem"]

log = logging.getLogger(__name__)
METHODS = ("fast", "paper")
CAPS = ("input", "limit")


@dataclass
class GDPConfig:
    """Settings of GDP (both methods).

    delta_z: flexion step (rad). 0.01 rad (0.57°) moves a 10 cm finger's tip by ≤ 1 mm per
        root step, so the re-bent finger ends within about a millimetre of the surface; the
        middle and tip stages refine further (their levers are shorter). The paper does not
        state its step; ~300 iterations per frame suggests a coarser one (≈ 0.02–0.03 rad).
    size: bone-camera depth map size (px, square). 8 × 8 suffices: the view cone of a bone
        is only a few millimetres wide.
    fov_deg: bone-camera field of view (deg). 4° gives a cone radius of ~1.6 mm at the far
        end of a 45 mm bone.
    near: bone-camera near plane (m); small so a joint just inside the surface is seen.
    eps: a bone penetrates when its J2GS penetration depth exceeds this (m). Depth is
        exactly 0 when nothing renders; 0.1 mm ignores grazing tails of surfels.
    max_flexion: cap on every joint's flexion (rad); None uses the hand's joint limits
        (``hand.limits[:, 2, 1]``), the walk never goes past either.
    cap: how far a joint may be raised. "input" (default): at most to its input flexion
        angle ``max(input z, 0)`` (floored to the grid, and never past the limit above), so
        a joint that meets nothing returns to (within δz of) where it was instead of curling
        to its limit; the input pose penetrates, so the re-bent finger stops at or before
        contact and stays close to the input (less pose error). A hyperextended input joint
        (z < 0) stays flat (0): the walk only raises joints from the flattened pose.
        "limit": the paper's literal rule, raise until contact or the joint limit.
    chunk: candidate angles per finger in the first batched render of a stage in the fast
        method, doubling each further round (the scan stops once every finger has met the
        surface; any value gives the same result, only the work changes).
    threads: torch and numba threads during GDP; None leaves both settings alone. The
        tensors are tiny, and on a loaded 2-core machine 1 thread measured fastest.
    """

    delta_z: float = 0.01
    size: int = 8
    fov_deg: float = 4.0
    near: float = 1e-4
    eps: float = 1e-4
    max_flexion: float | None = None
    cap: str = "input"
    chunk: int = 16
    threads: int | None = 1

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> GshoiError:
            return GshoiError(f"GDPConfig.{name} = {getattr(self, name)!r}: {why}")

        if not (math.isfinite(self.delta_z) and 1e-4 <= self.delta_z <= 0.2):
            raise bad("delta_z", "must be a step in [1e-4, 0.2] rad (default 0.01)")
        if not (isinstance(self.size, int) and 1 <= self.size <= 64):
            raise bad("size", "must be an integer depth-map size in [1, 64] px (default 8)")
        if not (0.0 < self.fov_deg < 90.0):
            raise bad("fov_deg", "must be in (0, 90) degrees (default 4)")
        if not (0.0 < self.near < 0.01):
            raise bad("near", "must be in (0, 0.01) m (default 1e-4)")
        if not (math.isfinite(self.eps) and self.eps >= 0.0):
            raise bad("eps", "must be a finite depth >= 0 m (default 1e-4)")
        if self.max_flexion is not None and not (0.0 < self.max_flexion <= math.pi):
            raise bad("max_flexion", "must be None (joint limits) or in (0, pi] rad")
        if self.cap not in CAPS:
            raise bad("cap", f"must be one of {CAPS} (default 'input')")
        if not (isinstance(self.chunk, int) and self.chunk >= 1):
            raise bad("chunk", "must be a positive integer (default 16)")
        if self.threads is not None and not (isinstance(self.threads, int) and self.threads >= 1):
            raise bad("threads", "must be None or a positive integer")

    @property
    def cameras(self) -> CameraSettings:
        return CameraSettings(size=self.size, fov_deg=self.fov_deg, near=self.near)


@dataclass
class GDPResult:
    """De-penetrated poses and what GDP did."""

    pose: Tensor  # [F, 16, 3] axis-angle, MANO order (input dtype)
    trans: Tensor  # [F, 3] unchanged
    stats: dict = field(default_factory=dict)


@dataclass
class Problem:
    """Everything both methods share, in float64."""

    hand: object
    pose: Tensor  # [F, 16, 3]
    trans: Tensor  # [F, 3]
    shape: Tensor | None  # [F, S] or None
    euler: Tensor  # [F, 15, 3]
    steps: np.ndarray  # [F, 5, 3] int: the most flexion steps of each finger joint (limit and cap)
    cfg: GDPConfig
    gaussians: object
    chain: FingerChain | None  # None: full forward kinematics for every candidate
    renders: int = 0
    render_calls: int = 0
    iterations: int = 0

    @property
    def frames(self) -> int:
        return int(self.pose.shape[0])

    def candidate_poses(self, frames: Tensor, fingers: Tensor, ks: Tensor) -> Tensor:
        """Poses of frames [M] with finger [M] flexed to ks [M, 3] steps → [M, 16, 3].

        The finger's three joints are recomposed from its Euler angles with z = k·δz; every
        other joint keeps its input axis-angle exactly.
        """
        M = frames.shape[0]
        joints = torch.as_tensor(FINGER_JOINT_IDS, device=self.pose.device)[fingers]  # [M, 3]
        eul = self.euler[frames[:, None], joints - 1].clone()  # [M, 3 joints, 3]
        eul[..., 2] = ks.to(eul.dtype) * self.cfg.delta_z
        aa = self.hand.euler_to_pose(eul, self.pose.new_zeros(M, 3))[:, 1:]  # [M, 3, 3]
        pose = self.pose[frames].clone()
        pose[torch.arange(M)[:, None], joints] = aa
        return pose

    def keypoints(self, pose: Tensor, frames: Tensor) -> Tensor:
        """Forward kinematics of poses [M, 16, 3] that belong to frames [M] → keypoints [M, 21, 3]."""
        shape = None if self.shape is None else self.shape[frames]
        return self.hand.forward(pose, self.trans[frames], shape).keypoints

    def finger_keypoints(self, frames: np.ndarray, fingers: np.ndarray, ks: np.ndarray) -> Tensor:
        """Keypoints [M, 4, 3] (base to tip) of finger [M] of frame [M] flexed to ks [M, 3] steps."""
        if self.chain is not None:
            return torch.from_numpy(self.chain.keypoints(frames, fingers, ks))
        fr, fi = torch.as_tensor(frames), torch.as_tensor(fingers)
        kp = self.keypoints(self.candidate_poses(fr, fi, torch.as_tensor(ks)), fr)  # [M, 21, 3]
        return kp[torch.arange(len(frames))[:, None], torch.as_tensor(FINGER_KEYPOINT_IDS)[fi]]

    def pene_depth(self, chain: Tensor, bones: tuple[int, ...]) -> Tensor:
        """chain: [M, 4, 3] finger keypoints → [M, len(bones)] bone penetration depths (m); counts renders."""
        d = chain_pene_depth(chain, bones, self.gaussians, self.cfg.cameras)
        self.renders += int(d.numel())
        self.render_calls += int(d.numel() > 0)
        return d


def check_inputs(hand, pose: Tensor, trans: Tensor, gaussians, shape, method: str) -> None:
    if method not in METHODS:
        raise GshoiError(f"depenetrate: method must be one of {METHODS}, got {method!r}")
    if not isinstance(pose, Tensor) or pose.dim() != 3 or tuple(pose.shape[1:]) != (NUM_JOINTS, 3):
        raise ShapeError(f"depenetrate: pose must be [F, 16, 3] axis-angle, got {tuple(np.shape(pose))}")
    F = pose.shape[0]
    if not isinstance(trans, Tensor) or tuple(trans.shape) != (F, 3):
        raise ShapeError(f"depenetrate: trans must be [F, 3] = [{F}, 3], got {tuple(np.shape(trans))}")
    if not bool(torch.isfinite(pose).all()) or not bool(torch.isfinite(trans).all()):
        raise GshoiError("depenetrate: pose or trans contains NaN or Inf values; fix the input track")
    if shape is not None and not bool(torch.isfinite(torch.as_tensor(shape)).all()):
        raise GshoiError("depenetrate: shape contains NaN or Inf values")
    for name in ("means", "quats", "scales", "opacities"):
        if not hasattr(gaussians, name):
            raise GshoiError(f"depenetrate: gaussians has no field {name!r}; pass gshoi.gaussians.Gaussians")
    if gaussians.means.dim() != 2:
        raise ShapeError(
            f"depenetrate: object gaussians must be unbatched [N, 3], got {tuple(gaussians.means.shape)}"
        )


def prepare(hand, pose: Tensor, trans: Tensor, shape, gaussians, cfg: GDPConfig) -> Problem:
    p64 = pose.detach().to(torch.float64)
    t64 = trans.detach().to(torch.float64)
    s64 = None
    if shape is not None:
        s64 = torch.as_tensor(shape).detach().to(torch.float64)
        s64 = s64.reshape(1, -1).expand(p64.shape[0], -1) if s64.dim() == 1 else s64
    euler = hand.pose_to_euler(p64)  # [F, 15, 3]
    hi = hand.limits[:, 2, 1].detach().double().cpu().numpy()  # [15] flexion upper limits
    if cfg.max_flexion is not None:
        hi = np.minimum(hi, cfg.max_flexion)
    steps = np.floor(np.maximum(hi, 0.0)[FINGER_JOINT_IDS - 1] / cfg.delta_z + 1e-9).astype(np.int64)
    steps = np.broadcast_to(steps, (p64.shape[0], 5, 3))  # [F, 5, 3]
    if cfg.cap == "input":  # at most the input flexion, 0 for a hyperextended joint; the 1e-6 step
        z = euler[:, FINGER_JOINT_IDS - 1, 2].cpu().numpy()  # absorbs float32 rounding of the input
        steps = np.minimum(steps, np.floor(np.maximum(z, 0.0) / cfg.delta_z + 1e-6).astype(np.int64))
    chain = FingerChain.build(hand, p64, t64, s64, euler, cfg.delta_z, int(steps.max(initial=0)))
    if chain is None:
        log.debug("GDP: %s is not a per-finger chain; full forward kinematics per candidate", type(hand))
    return Problem(hand, p64, t64, s64, euler, steps, cfg, gaussians, chain)


@contextmanager
def threads(n: int | None) -> Iterator[None]:
    """Torch intra-op threads (process-wide) and numba threads (this thread) set to n, then restored."""
    if n is None:
        yield
        return
    try:
        import numba
    except ImportError:  # the renderer reports the missing dependency itself
        numba = None
    before = torch.get_num_threads()
    nb_before = numba.get_num_threads() if numba is not None else None
    torch.set_num_threads(n)
    if numba is not None:
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    try:
        yield
    finally:
        torch.set_num_threads(before)
        if numba is not None:
            numba.set_num_threads(nb_before)


def initial_depths(prob: Problem) -> Tensor:
    """Penetration depth of every bone of every finger in the input poses → [F, 5, 3]."""
    F = prob.frames
    frames = torch.arange(F)
    kp = prob.keypoints(prob.pose, frames)  # [F, 21, 3]
    return prob.pene_depth(kp[:, FINGER_KEYPOINT_IDS].reshape(F * 5, 4, 3), (0, 1, 2)).reshape(F, 5, 3)


def finish(prob: Problem, d0: Tensor, plan: dict, t0: float, method: str) -> tuple[Tensor, dict]:
    """Compose the re-posed fingers into the output pose and gather the stats.

    plan: (frame, finger) → (steps [3] or None to keep the original, depths [3], freed).
    """
    out = prob.pose.clone()
    final = d0.clone()
    fixed, unfreed = 0, []
    for (f, l), (k, d, freed) in sorted(plan.items()):
        if not freed:
            unfreed.append((f, l))
        if k is None:
            continue
        pose = prob.candidate_poses(torch.tensor([f]), torch.tensor([l]), torch.as_tensor(k)[None])[0]
        j = FINGER_JOINT_IDS[l]
        out[f, j] = pose[j]
        final[f, l] = d
        fixed += int(freed)
    per_finger = final.max(-1).values * 1e3  # [F, 5] mm
    stats = {
        "method": method,
        "frames": prob.frames,
        "fingers_penetrating": len(plan),
        "fingers_fixed": fixed,
        "unfreed": unfreed,
        "unfreed_names": [(f, FINGERS[l]) for f, l in unfreed],
        "iterations": prob.iterations,
        "renders": prob.renders,
        "render_calls": prob.render_calls,
        "time_s": time.perf_counter() - t0,
        "initial_pd_mm": (d0.max(-1).values * 1e3).tolist(),
        "final_pd_mm": per_finger.tolist(),
        "steps": {
            f"{f},{FINGERS[l]}": (None if k is None else [int(x) for x in k])
            for (f, l), (k, _, _) in plan.items()
        },
        "config": asdict(prob.cfg),
    }
    return out, stats


def resolve_unfreed(d0: Tensor, f: int, l: int, k: np.ndarray, d_flat: Tensor) -> tuple:
    """Keep the less penetrating of the original (steps None) and the flat pose (ties: original)."""
    if float(d_flat.sum()) < float(d0[f, l].sum()):
        return k, d_flat, False
    return None, d0[f, l], False
