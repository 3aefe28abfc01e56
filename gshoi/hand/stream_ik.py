"""Streaming inverse kinematics: tracker keypoints → OpenHand pose, one frame at a time.

The teleop loop (tracker → IK → denoise → retarget → servo) needs a hand pose for every
tracker frame, at the tracker's rate (120–295 Hz for a Leap), with a bounded cost per frame.
:func:`gshoi.hand.fit.fit_pose` solves whole tracks (with the same analytic Jacobian, but
per-call set-up and a Python solver loop: 15–30 frames/s when called per frame);
:class:`StreamingIK` solves the same objective for one frame, warm-started from the previous
frame's solution, in compiled code (numba) with an analytic Jacobian: tens of microseconds
per frame (docs/hand.md has the measured figures).

Objective of a frame (fit_pose's, for one frame, plus a pull to the previous solution):

    Σ_k c_k ‖FK(θ)_k − y_k‖²                          keypoint error (confidence c ∈ [0, 1])
  + w_lim² ‖relu(lo − e) + relu(e − hi)‖²             joint limits (a penalty, as fit_pose)
  + w_prior² ‖e‖²                                     a faint pull to the flat hand
  + w_smooth² (‖e − e⁻‖² + ‖t − t⁻‖² + ‖log(R R⁻ᵀ)‖²)  temporal: towards the previous frame

θ = (global rotation R, wrist translation t, 15 × 3 bone-local Euler angles e); ⁻ marks the
previous frame's solution. fit_pose's smoothness uses the axis-angle difference of the global
orientation, which equals ``log(R R⁻ᵀ)`` to first order; the rotation is updated on the
manifold (``R ← exp(δ) R``), so there is no singularity at π.

Each frame runs a few Levenberg-Marquardt trials (fit_pose's damping and stopping rules).
The global pose is re-initialised by a Kabsch fit of the palm keypoints
(:data:`gshoi.hand.topology.PALM_KEYPOINTS`, which move rigidly with the wrist) when the track is
lost (the first frame, after :meth:`StreamingIK.reset`, after ``lost_after`` frames without
enough keypoints) or when the warm-started solution's error jumps (above ``reinit_error``
and ``jump_ratio`` × the track's running mean error); then the candidate with the lower
keypoint error wins.

Missing data: a keypoint with a non-finite coordinate counts as missing (confidence 0), as
does a non-finite confidence. A frame with fewer than 3 usable keypoints (fewer than 3 palm
keypoints while lost) is not solved: the last solution is **held** and reported with
``status="held"`` (``"lost"`` before any solution, with the flat hand at the origin). Only a
wrong array shape raises (:class:`~gshoi.errors.ShapeError`, a ``GshoiError``), so that one
bad tracker frame never stops a control loop.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from gshoi.errors import GshoiError, ShapeError, require
from gshoi.hand.openhand import OpenHand
from gshoi.hand.topology import (
    FINGER_JOINTS,
    FINGER_KEYPOINTS,
    FINGERS,
    KEYPOINT_OF_JOINT,
    KEYPOINTS_FROM_MANO21,
    MANO_PARENTS,
    NUM_KEYPOINTS,
    PALM_KEYPOINTS,
)

#: Result statuses: solved warm; solved after a Kabsch re-initialisation; not solved (the
#: last solution held); not solved and no solution yet (flat hand at the origin).
STATUSES = ("tracked", "reinit", "held", "lost")
_MIN_KEYPOINTS = 3
_ERROR_EMA = 0.05  # weight of a new frame in the running mean error (≈ 20 frames)


@dataclass(frozen=True)
class IKResult:
    """One frame's solution (float64 numpy arrays; OpenHand's pose format)."""

    pose: np.ndarray  # [16, 3] axis-angle: global orientation, then 15 bone-local rotations
    trans: np.ndarray  # [3] wrist position (m)
    euler: np.ndarray  # [15, 3] bone-local Euler angles (twist, abduction, flexion), rad
    keypoints: np.ndarray  # [21, 3] FK keypoints of the solution (MediaPipe order, m)
    error_m: float  # confidence-weighted mean keypoint distance (m); NaN when not solved
    iterations: int  # Levenberg-Marquardt trials this frame (all candidates)
    status: str  # one of STATUSES

    @property
    def solved(self) -> bool:
        """True when this frame was solved (status "tracked" or "reinit")."""
        return self.status in ("tracked", "reinit")


@dataclass(frozen=True)
class _Constants:
    """OpenHand's kinematic chain for one side and shape, as float64 arrays for the kernel."""

    parent: np.ndarray  # [16] int64 MANO parents (−1 for the wrist)
    rel: np.ndarray  # [16, 3, 3] A_parentᵀ A_k (rest frames A)
    A0: np.ndarray  # [3, 3] the wrist's rest frame
    p0: np.ndarray  # [3] the wrist's rest position
    off: np.ndarray  # [16, 3] joint k's rest offset in its parent's frame (row 0 unused)
    tip_joint: np.ndarray  # [5] int64 distal joint of each finger (thumb … pinky)
    tip_off: np.ndarray  # [5, 3] tip offset in the distal joint's frame
    kp_src: np.ndarray  # [21] int64 MANO+tips index of each MediaPipe keypoint
    chain: np.ndarray  # [21, 3] int64 joints whose angles move each keypoint (−1 pads)
    lo: np.ndarray  # [15, 3] Euler limits (rad)
    hi: np.ndarray  # [15, 3]
    rest: np.ndarray  # [21, 3] rest keypoints of this shape

    def kernel_args(self) -> tuple:
        c = self
        return c.parent, c.rel, c.A0, c.p0, c.off, c.tip_joint, c.tip_off, c.kp_src, c.chain


def hand_constants(hand: OpenHand, shape: torch.Tensor | None = None) -> _Constants:
    """The kernel's constants of ``hand`` (right or left) with ``shape`` [21] (default zeros)."""
    with torch.no_grad():
        frames = hand.rest_frames.double().cpu().numpy()
        rest = hand.rest_keypoints(None if shape is None else shape.double().cpu()).double().cpu().numpy()
        limits = hand.limits.double().cpu().numpy()
    parent = np.array(MANO_PARENTS, dtype=np.int64)
    p = rest[KEYPOINT_OF_JOINT]
    rel = np.tile(np.eye(3), (16, 1, 1))
    off = np.zeros((16, 3))
    for k in range(1, 16):
        rel[k] = frames[parent[k]].T @ frames[k]
        off[k] = frames[parent[k]].T @ (p[k] - p[parent[k]])
    tip_joint = np.array([FINGER_JOINTS[f][2] for f in FINGERS], dtype=np.int64)
    tip_off = np.stack(
        [frames[k].T @ (rest[FINGER_KEYPOINTS[f][3]] - p[k]) for f, k in zip(FINGERS, tip_joint, strict=True)]
    )
    kp_src = np.asarray(KEYPOINTS_FROM_MANO21, dtype=np.int64)
    chain = np.full((NUM_KEYPOINTS, 3), -1, dtype=np.int64)
    for i, m in enumerate(kp_src):
        j = int(tip_joint[m - 16]) if m >= 16 else int(parent[m])
        joints = []
        while j > 0:
            joints.append(j)
            j = int(parent[j])
        chain[i, : len(joints)] = joints[::-1]
    return _Constants(
        parent=parent,
        rel=rel,
        A0=frames[0].copy(),
        p0=p[0].copy(),
        off=off,
        tip_joint=tip_joint,
        tip_off=tip_off,
        kp_src=kp_src,
        chain=chain,
        lo=np.ascontiguousarray(limits[..., 0]),
        hi=np.ascontiguousarray(limits[..., 1]),
        rest=rest,
    )


def kabsch_np(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted rigid fit dst ≈ R src + t. src, dst: [P, 3], w: [P] → R [3, 3], t [3]."""
    w = w / max(float(w.sum()), 1e-12)
    mu_s, mu_d = w @ src, w @ dst
    H = ((src - mu_s) * w[:, None]).T @ (dst - mu_d)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, mu_d - R @ mu_s


class StreamingIK:
    """Per-frame, warm-started IK for :class:`~gshoi.hand.openhand.OpenHand` (either side).

    Args:
        hand: an OpenHand (right or left); its limits and rest skeleton are read once.
        shape: [21] OpenHand shape, fixed per user (see :func:`gshoi.hand.fit.calibrate_shape`);
            default zeros (the mid-size adult).
        iterations: Levenberg-Marquardt trials per tracked frame (a ceiling: it stops earlier
            on fit_pose's convergence rules).
        init_iterations: trials after a (re-)initialisation, which starts far from the answer.
        smooth: weight of the pull towards the previous frame's solution (m per rad, as
            fit_pose's ``smooth_weight``); 0 disables it.
        limit_weight, prior_weight: fit_pose's joint-limit and flat-hand weights.
        reinit_error, jump_ratio: a warm solution whose mean keypoint error exceeds both
            ``reinit_error`` (m) and ``jump_ratio`` × the running mean error of the track (an
            error *jump*, so that a user whose hand fits badly throughout is not retried on
            every frame) is retried from a Kabsch fit of the palm; the lower-error candidate
            is kept.
        lost_after: after this many consecutive frames that could not be solved, the track
            counts as lost and the next frame starts from Kabsch.
        tol, rtol: fit_pose's stopping rules (largest step; relative cost decrease).
    """

    def __init__(
        self,
        hand: OpenHand,
        shape: torch.Tensor | np.ndarray | None = None,
        *,
        iterations: int = 4,
        init_iterations: int = 40,
        smooth: float = 0.01,
        limit_weight: float = 0.05,
        prior_weight: float = 1e-4,
        reinit_error: float = 0.01,
        jump_ratio: float = 3.0,
        lost_after: int = 10,
        tol: float = 1e-7,
        rtol: float = 1e-5,
    ) -> None:
        if not isinstance(hand, OpenHand):
            raise GshoiError(
                f"StreamingIK needs an OpenHand (its analytic kinematics), got {type(hand).__name__}; "
                "use gshoi.hand.fit.fit_pose for other hand models"
            )
        if shape is not None:
            shape = torch.as_tensor(np.asarray(shape, dtype=np.float64))
            if shape.shape != (hand.shape_dim,):
                raise ShapeError(f"shape must be [{hand.shape_dim}], got {tuple(shape.shape)}")
            if not bool(torch.isfinite(shape).all()):
                raise GshoiError("StreamingIK: shape contains NaN or Inf")
        for name, v in (("iterations", iterations), ("init_iterations", init_iterations)):
            if int(v) < 1:
                raise GshoiError(f"StreamingIK: {name} must be ≥ 1, got {v}")
        for name, v in (
            ("smooth", smooth),
            ("limit_weight", limit_weight),
            ("prior_weight", prior_weight),
            ("reinit_error", reinit_error),
            ("jump_ratio", jump_ratio),
        ):
            if not (np.isfinite(v) and v >= 0):
                raise GshoiError(f"StreamingIK: {name} must be a finite number ≥ 0, got {v}")
        require("numba", "numba")
        from gshoi.hand import _stream_ik_numba as kernels

        self._k = kernels
        self.hand = hand
        self.side = hand.side
        self.shape = None if shape is None else shape.numpy().copy()
        self.iterations = int(iterations)
        self.init_iterations = int(init_iterations)
        self.smooth = float(smooth)
        self.limit_weight = float(limit_weight)
        self.prior_weight = float(prior_weight)
        self.reinit_error = float(reinit_error)
        self.jump_ratio = float(jump_ratio)
        self.lost_after = int(lost_after)
        self.tol = float(tol)
        self.rtol = float(rtol)
        self._c = hand_constants(hand, shape)
        self._args = self._c.kernel_args()
        self._palm = np.asarray(PALM_KEYPOINTS)
        self.reset()

    # -- state ------------------------------------------------------------------------------
    def clone(self) -> StreamingIK:
        """A solver with these settings and constants and a track of its own (the teleop loop's
        online mode solves the denoised frames apart from the raw ones)."""
        other = copy.copy(self)
        other.reset()
        return other

    def reset(self) -> None:
        """Forget the track: the next frame starts from a Kabsch fit of its palm keypoints."""
        self._R: np.ndarray | None = None  # [3, 3] previous solution
        self._t: np.ndarray | None = None  # [3]
        self._e: np.ndarray | None = None  # [15, 3]
        self._last: IKResult | None = None
        self._unsolved = 0
        self._lost = True
        self._mean_error: float | None = None  # running mean (EMA) of the solved frames' errors

    @property
    def tracking(self) -> bool:
        """True while the next frame will be warm-started from a previous solution."""
        return not self._lost

    @property
    def last(self) -> IKResult | None:
        """The latest solved frame's result (None before the first)."""
        return self._last

    def warmup(self) -> float:
        """Compile (or load from numba's on-disk cache) the kernel; returns the seconds it took.

        The first :meth:`step` does this anyway; a control loop calls it before it starts.
        """
        t0 = time.perf_counter()
        probe = StreamingIK(self.hand, self.shape, iterations=1, init_iterations=1)
        probe.step(self._c.rest)
        return time.perf_counter() - t0

    # -- solving ----------------------------------------------------------------------------
    def step(self, keypoints: np.ndarray | torch.Tensor, confidence: np.ndarray | None = None) -> IKResult:
        """Solve one frame.

        keypoints: [21, 3] MediaPipe order, metres (non-finite rows = missing);
        confidence: [21] in [0, 1] (default 1; non-finite = 0) → :class:`IKResult`.
        """
        y, w = self._inputs(keypoints, confidence)
        valid = w > 0
        palm_ok = int(valid[self._palm].sum()) >= _MIN_KEYPOINTS
        if int(valid.sum()) < _MIN_KEYPOINTS or (self._lost and not palm_ok):
            return self._hold()
        if self._lost:
            res = self._solve_init(y, w)
        else:
            res = self._solve(y, w, self._R, self._t, self._e, self.iterations, self.smooth, "tracked")
            jump = max(self.reinit_error, self.jump_ratio * (self._mean_error or 0.0))
            if res is not None and res[0].error_m > jump and palm_ok:
                alt = self._solve_init(y, w)
                if alt is not None:
                    its = res[0].iterations + alt[0].iterations
                    best = alt if alt[0].error_m < res[0].error_m else res
                    res = (_with(best[0], iterations=its), *best[1:])
        if res is None:  # non-finite solution: should not happen, but never publish it
            self._lost = True
            return self._hold()
        result, R, t, e = res
        self._R, self._t, self._e = R, t, e
        self._last = result
        m = self._mean_error
        self._mean_error = result.error_m if m is None else m + _ERROR_EMA * (result.error_m - m)
        self._unsolved = 0
        self._lost = False
        return result

    def _inputs(self, keypoints, confidence) -> tuple[np.ndarray, np.ndarray]:
        """(targets [21, 3] with zeros where missing, weights [21] in [0, 1])."""
        kp = np.asarray(keypoints.detach().cpu() if isinstance(keypoints, torch.Tensor) else keypoints)
        if kp.shape != (NUM_KEYPOINTS, 3):
            raise ShapeError(f"keypoints must be [21, 3] (MediaPipe order, m), got {kp.shape}")
        kp = kp.astype(np.float64, copy=False)
        finite = np.isfinite(kp).all(-1)
        if confidence is None:
            w = finite.astype(np.float64)
        else:
            c = np.asarray(confidence.detach().cpu() if isinstance(confidence, torch.Tensor) else confidence)
            if c.shape != (NUM_KEYPOINTS,):
                raise ShapeError(f"confidence must be [21], got {c.shape}")
            c = c.astype(np.float64, copy=False)
            w = np.where(finite & np.isfinite(c), np.clip(c, 0.0, 1.0), 0.0)
        y = np.where(finite[:, None], kp, 0.0)
        return y, np.ascontiguousarray(w)

    def _solve(self, y, w, R, t, e, iterations, smooth, status):
        """Run the kernel from (R, t, e); None if the answer is not finite."""
        R, t, e = R.copy(), t.copy(), e.copy()
        pR, pt, pe = (self._R, self._t, self._e) if self._R is not None else (R.copy(), t.copy(), e.copy())
        ws = smooth if self._R is not None else 0.0
        kp = np.empty((NUM_KEYPOINTS, 3))
        pose = np.empty((16, 3))
        c = self._c
        _cost, err, its = self._k.solve_frame(
            R, t, e, y, w, pR, pt, pe, ws, self.limit_weight, self.prior_weight, c.lo, c.hi,
            iterations, self.tol, self.rtol, 1e-3, *self._args, kp, pose,
        )  # fmt: skip
        if not (np.isfinite(err) and np.isfinite(pose).all() and np.isfinite(t).all()):
            return None
        return IKResult(pose, t.copy(), e.copy(), kp, float(err), int(its), status), R, t, e

    def _solve_init(self, y, w):
        """Kabsch on the palm for the global pose, fingers from the previous solution (or flat)."""
        palm = self._palm[w[self._palm] > 0]
        R, tk = kabsch_np(self._c.rest[palm], y[palm], w[palm])
        # FK of the rest pose rotated by R about the wrist: R (x − p0) + p0 + trans.
        t = tk + R @ self._c.p0 - self._c.p0
        e = self._e if self._e is not None else np.zeros((15, 3))
        return self._solve(y, w, R, t, e, self.init_iterations, 0.0, "reinit")

    def _hold(self) -> IKResult:
        self._unsolved += 1
        if self._unsolved >= self.lost_after:
            self._lost = True
        last = self._last
        if last is None:
            pose = np.zeros((16, 3))
            return IKResult(
                pose, np.zeros(3), np.zeros((15, 3)), self._c.rest.copy(), float("nan"), 0, "lost"
            )
        return _with(last, error_m=float("nan"), iterations=0, status="held")


def _with(r: IKResult, **changes) -> IKResult:
    return replace(r, **changes)
