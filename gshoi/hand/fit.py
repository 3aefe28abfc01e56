"""Fit hand poses to keypoints (paper Eq. 3, tracker IK) and calibrate bone lengths.

``fit_pose`` solves, per track, a damped Gauss-Newton (Levenberg-Marquardt) problem over
every frame's global orientation θ (axis-angle), translation t and 15 × 3 bone-local Euler
angles e (x_f = [θ_f, t_f, e_f], 51 numbers):

    Σ_f Σ_k c_fk ‖FK(x_f)_k − y_fk‖²                 keypoint error (confidence c)
  + w_lim² Σ_f ‖relu(lo − e_f) + relu(e_f − hi)‖²   joint limits
  + Σ_f Σ_i W_i² ((Δᵖ x)_f,i)²                       temporal smoothness (:class:`Smoothness`)
  + w_prior² Σ_f ‖e_f‖²                             a faint pull to the flat hand

Δᵖ is the p-th difference over frames (p = 1: velocity, p = 2: acceleration). Frames couple
only through the smoothness term, which ties each parameter to itself up to p frames away,
so the normal equations are block banded and are solved exactly by a block-banded Cholesky
factorisation: the cost is linear in the number of frames.

Jacobians: for :class:`~gshoi.hand.openhand.OpenHand` they are analytic, computed in
compiled code by the streaming IK's kernels (:mod:`gshoi.hand._fit_numba`); for any other
:class:`~gshoi.hand.base.HandModel` (and as the tests' reference) they come from
forward-mode autodiff, one JVP per parameter (``jacobian="jvp"``), about 30× slower on a
10-frame window (``bench/denoise.py``, ``fit_alone``).

The global pose is initialised by a Kabsch fit of the palm keypoints, which move rigidly
with the wrist, so the solver never starts on the wrong side of the hand.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gshoi import geometry as geo
from gshoi.errors import GshoiError, ShapeError
from gshoi.hand.base import HandModel
from gshoi.hand.topology import KEYPOINT_PARENTS, NUM_KEYPOINTS, PALM_KEYPOINTS

log = logging.getLogger(__name__)

__all__ = ["PALM_KEYPOINTS", "FitResult", "Smoothness", "calibrate_shape", "fit_pose", "fit_track", "kabsch"]

_NP = 3 + 3 + 45  # parameters per frame: global orient, trans, Euler angles
JACOBIANS = ("auto", "analytic", "jvp")

#: (cost [N], JᵀJ [N, 51, 51] or None, −Jᵀr [N, 51] or None) of the frame-local terms at x [N, 51]
Linearizer = Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | None, np.ndarray | None]]


@dataclass
class FitResult:
    """Output of :func:`fit_pose` (B tracks of F frames)."""

    pose: Tensor  # [B, F, 16, 3] axis-angle
    trans: Tensor  # [B, F, 3]
    shape: Tensor  # [B, S]
    euler: Tensor  # [B, F, 15, 3]
    keypoint_error: Tensor  # [B, F] mean keypoint distance (m), confidence-weighted
    iterations: int


@dataclass(frozen=True)
class Smoothness:
    """Temporal smoothness of :func:`fit_pose`, with one weight per parameter group.

    The term is Σ_f Σ_i W_i² ((Δᵖ x)_f,i)², p = ``order``. With ``metric`` (the default) each
    parameter is weighed by the keypoint motion it causes: W_i² = w_g² S_i, with w_g the
    group's weight (``trans``, ``rot`` for the global orientation, ``fingers``) and S_i the
    squared norm of its Jacobian column summed over the 21 keypoints at the flat rest pose
    (rotations averaged over each joint's three axes, so S = ⅔ Σ_k ‖p_k − p_joint‖² over the
    keypoints the joint moves). For translation S = 21, so ``trans = w`` makes an
    acceleration (order 2, m/frame²) of the whole hand cost w² times what a keypoint
    residual of the same size at every keypoint costs: the weights are dimensionless and
    comparable across groups. ``metric=False`` uses W_i = w_g on the raw parameters (m, rad).

    :meth:`legacy` is the original single-weight term (first differences of all raw
    parameters), kept for the ablation.
    """

    trans: float = 0.0
    rot: float = 0.0
    fingers: float = 0.0
    order: int = 2
    metric: bool = True

    def __post_init__(self) -> None:
        if self.order not in (1, 2):
            raise GshoiError(f"smoothness order must be 1 or 2, got {self.order}")
        for name in ("trans", "rot", "fingers"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise GshoiError(f"smoothness weight {name} must be a finite number >= 0, got {v}")

    @classmethod
    def legacy(cls, weight: float) -> Smoothness:
        """The original term: ``weight``² Σ_f ‖x_f − x_{f−1}‖² over all raw parameters (m per rad)."""
        return cls(weight, weight, weight, order=1, metric=False)

    @property
    def active(self) -> bool:
        return max(self.trans, self.rot, self.fingers) > 0


def kabsch(src: Tensor, dst: Tensor, w: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Weighted rigid fit dst ≈ R src + t. src, dst: [N, P, 3], w: [N, P] → R [N,3,3], t [N,3]."""
    if w is None:
        w = torch.ones(src.shape[:-1], dtype=src.dtype, device=src.device)
    w = w / w.sum(-1, keepdim=True).clamp_min(1e-12)
    mu_s = (w.unsqueeze(-1) * src).sum(-2)
    mu_d = (w.unsqueeze(-1) * dst).sum(-2)
    H = ((src - mu_s.unsqueeze(-2)) * w.unsqueeze(-1)).transpose(-1, -2) @ (dst - mu_d.unsqueeze(-2))
    U, _, Vh = torch.linalg.svd(H)
    d = torch.sign(torch.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2)))
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    R = Vh.transpose(-1, -2) @ D @ U.transpose(-1, -2)
    return R, mu_d - (R @ mu_s.unsqueeze(-1)).squeeze(-1)


def _unpack(x: Tensor, hand: HandModel) -> tuple[Tensor, Tensor]:
    """x: [N, 51] → pose [N, 16, 3], trans [N, 3]."""
    euler = x[:, 6:].reshape(-1, 15, 3)
    return hand.euler_to_pose(euler, x[:, :3]), x[:, 3:6]


def _jacobian(fn, x: Tensor, basis: Tensor) -> Tensor:
    """Per-row Jacobians of a row-wise function: x [N, n] → [N, R, n], one JVP per column."""
    J = torch.func.vmap(lambda v: torch.func.jvp(fn, (x,), (v.expand_as(x),))[1])(basis)
    return J.permute(1, 2, 0)


def jvp_linearizer(
    hand: HandModel, y: Tensor, conf: Tensor, shape: Tensor, limit_weight: float, prior_weight: float
) -> Linearizer:
    """Frame-local terms by autodiff (any hand model; the reference for the analytic one).

    y: [B, F, 21, 3] targets (zeros where missing), conf: [B, F, 21], shape: [B, S]; the
    residuals are evaluated in y's dtype.
    """
    B, F = y.shape[:2]
    dt = y.dtype
    sw = conf.reshape(B * F, NUM_KEYPOINTS, 1).sqrt()
    yt = y.reshape(B * F, NUM_KEYPOINTS, 3)
    shape_n = shape.unsqueeze(1).expand(B, F, -1).reshape(B * F, -1)
    lim = hand.limits.to(y).reshape(45, 2)
    eye = torch.eye(_NP, dtype=dt)

    def residual(xv: Tensor) -> Tensor:  # [N, 51] → [N, 63 + 45 + 45]
        pose, trans = _unpack(xv, hand)
        kp = hand.forward(pose, trans, shape_n).keypoints
        r_kp = (sw * (kp - yt)).reshape(-1, 63)
        e = xv[:, 6:]
        r_lim = limit_weight * (torch.relu(lim[:, 0] - e) + torch.relu(e - lim[:, 1]))
        return torch.cat([r_kp, r_lim, prior_weight * e], -1)

    def lin(x: np.ndarray, want_jac: bool):
        xt = torch.as_tensor(x, dtype=dt)
        r = residual(xt)
        cost = (r.double() ** 2).sum(-1).numpy()
        if not want_jac:
            return cost, None, None
        J = _jacobian(residual, xt, eye).double()  # [N, R, 51]
        H = (J.transpose(1, 2) @ J).numpy()
        g = -(J.transpose(1, 2) @ r.double().unsqueeze(-1)).squeeze(-1).numpy()
        return cost, H, g

    return lin


def analytic_linearizer(
    hand, y: Tensor, conf: Tensor, shape: Tensor, limit_weight: float, prior_weight: float
) -> Linearizer:
    """Frame-local terms with the analytic Jacobian (OpenHand; float64, compiled).

    y: [B, F, 21, 3] targets (zeros where missing), conf: [B, F, 21], shape: [B, S].
    """
    from gshoi.hand import _fit_numba as kern
    from gshoi.hand.stream_ik import hand_constants

    B, F = y.shape[:2]
    consts = [hand_constants(hand, shape[b]) for b in range(B)]
    c = consts[0]
    p0 = np.stack([k.p0 for k in consts])
    off = np.stack([k.off for k in consts])
    tip_off = np.stack([k.tip_off for k in consts])
    yn = np.ascontiguousarray(y.detach().cpu().double().numpy().reshape(B * F, NUM_KEYPOINTS, 3))
    wn = np.ascontiguousarray(conf.detach().cpu().double().numpy().reshape(B * F, NUM_KEYPOINTS))
    track = np.repeat(np.arange(B, dtype=np.int64), F)
    wl, wp = float(limit_weight), float(prior_weight)

    def lin(x: np.ndarray, want_jac: bool):
        N = x.shape[0]
        cost = np.empty(N)
        kp = np.empty((N, NUM_KEYPOINTS, 3))
        H = np.empty((N, _NP, _NP)) if want_jac else np.empty((1, _NP, _NP))
        g = np.empty((N, _NP)) if want_jac else np.empty((1, _NP))
        kern.linearize(
            np.ascontiguousarray(x, dtype=np.float64), yn, wn, track, wl, wp, c.lo, c.hi,
            c.parent, c.rel, c.A0, p0, off, c.tip_joint, tip_off, c.kp_src, c.chain,
            want_jac, H, g, cost, kp,
        )  # fmt: skip
        return (cost, H, g) if want_jac else (cost, None, None)

    return lin


def _resolve_jacobian(hand: HandModel, jacobian: str) -> str:
    if jacobian not in JACOBIANS:
        raise GshoiError(f"jacobian must be one of {JACOBIANS}, got {jacobian!r}")
    from gshoi.hand.openhand import OpenHand

    is_open = isinstance(hand, OpenHand)
    if jacobian == "analytic" and not is_open:
        raise GshoiError(f"the analytic Jacobian needs an OpenHand, got {type(hand).__name__}; use 'jvp'")
    if jacobian == "auto":
        return "analytic" if is_open else "jvp"
    return jacobian


def make_linearizer(kind: str, hand, y, conf, shape, limit_weight, prior_weight) -> Linearizer:
    """The frame-local linearizer of a Jacobian kind ("analytic" or "jvp"); arguments as above."""
    fn = analytic_linearizer if kind == "analytic" else jvp_linearizer
    return fn(hand, y, conf, shape, limit_weight, prior_weight)


def smoothness_weights(hand: HandModel, shape: Tensor, smooth: Smoothness, kind: str) -> np.ndarray:
    """Squared per-parameter smoothness weights W² [B, 51] for shapes [B, S] (see :class:`Smoothness`)."""
    B = shape.shape[0]
    w = np.concatenate([np.full(3, smooth.rot), np.full(3, smooth.trans), np.full(45, smooth.fingers)])
    W2 = np.tile(w**2, (B, 1))
    if not smooth.metric:
        return W2
    y = torch.zeros(B, 1, NUM_KEYPOINTS, 3, dtype=torch.float64)
    conf = torch.ones(B, 1, NUM_KEYPOINTS, dtype=torch.float64)
    lin = make_linearizer(kind, hand, y, conf, shape.double(), 0.0, 0.0)
    _, H, _ = lin(np.zeros((B, _NP)), True)
    S = np.diagonal(H, axis1=-2, axis2=-1).copy()  # [B, 51]
    rot = S[:, :3].mean(-1, keepdims=True)
    fing = S[:, 6:].reshape(B, 15, 3).mean(-1, keepdims=True)
    S = np.concatenate([np.repeat(rot, 3, 1), S[:, 3:6], np.repeat(fing, 3, -1).reshape(B, 45)], 1)
    return W2 * S


@contextmanager
def _few_threads(work: int):
    """Run tiny problems on one intra-op thread.

    For a handful of frames every torch op is a few microseconds of work, and a second
    OpenMP thread only adds synchronisation: measured here, a warm-started single-frame fit
    took 71 ms on 1 thread and 385 ms on 2 while other processes loaded the cores. The
    setting is process-wide, so it is restored on exit; CUDA work is unaffected.
    """
    before = torch.get_num_threads()
    if work > SMALL_PROBLEM or before == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


#: Problems up to this many frames (tracks × frames) run single-threaded on the CPU.
SMALL_PROBLEM = 64


def fit_pose(
    hand: HandModel,
    keypoints: Tensor,
    *,
    confidence: Tensor | None = None,
    shape: Tensor | None = None,
    init_pose: Tensor | None = None,
    init_trans: Tensor | None = None,
    smooth_weight: float = 0.0,
    smooth: Smoothness | None = None,
    limit_weight: float = 0.05,
    prior_weight: float = 1e-4,
    iterations: int = 60,
    tol: float = 1e-7,
    rtol: float = 1e-5,
    jacobian: str = "auto",
) -> FitResult:
    """Fit poses (and translations) of ``hand`` to target keypoints.

    Args:
        keypoints: [B, F, 21, 3] or [F, 21, 3] targets in MediaPipe order (m). NaN marks a
            missing keypoint (weight 0).
        confidence: [B, F, 21] or [F, 21] per-keypoint weights in [0, 1] (default 1).
        shape: [B, S] or [S] fixed shape (default zeros; see :func:`calibrate_shape`).
        init_pose, init_trans: [B, F, 16, 3], [B, F, 3] warm start (e.g. the previous
            solution); default: Kabsch on the palm plus a flat hand.
        smooth_weight: the legacy smoothness, :meth:`Smoothness.legacy` (frame-to-frame
            difference of all raw parameters, m per rad; 0 fits frames independently).
        smooth: per-group smoothness (:class:`Smoothness`); not together with ``smooth_weight``.
        limit_weight, prior_weight: weights of the joint-limit and flat-hand terms.
        iterations, tol, rtol: Levenberg-Marquardt budget; it stops when the largest step is
            below ``tol`` or no track's cost changes by more than ``rtol`` (relative).
        jacobian: "analytic" (OpenHand only), "jvp" (autodiff, any hand) or "auto".
    """
    if smooth is not None and smooth_weight:
        raise GshoiError("pass either smooth_weight (legacy) or smooth, not both")
    smooth = smooth if smooth is not None else Smoothness.legacy(float(smooth_weight))
    kind = _resolve_jacobian(hand, jacobian)
    work = keypoints.shape[0] * (keypoints.shape[1] if keypoints.dim() == 4 else 1)
    with _few_threads(work if keypoints.device.type == "cpu" else SMALL_PROBLEM + 1):
        return _fit_pose(hand, keypoints, confidence, shape, init_pose, init_trans, smooth,
                         limit_weight, prior_weight, iterations, tol, rtol, kind)  # fmt: skip


def _fit_pose(
    hand, keypoints, confidence, shape, init_pose, init_trans, smooth, limit_weight, prior_weight,
    iterations, tol, rtol, kind,
) -> FitResult:  # fmt: skip
    squeeze = keypoints.dim() == 3
    if squeeze:
        keypoints = keypoints.unsqueeze(0)
        confidence = None if confidence is None else confidence.unsqueeze(0)
        init_pose = None if init_pose is None else init_pose.unsqueeze(0)
        init_trans = None if init_trans is None else init_trans.unsqueeze(0)
    if keypoints.dim() != 4 or keypoints.shape[-2:] != (NUM_KEYPOINTS, 3):
        raise ShapeError(f"keypoints must be [B, F, 21, 3] or [F, 21, 3], got {tuple(keypoints.shape)}")
    device = keypoints.device
    keypoints = keypoints.cpu()  # the solver runs on the CPU
    B, F = keypoints.shape[:2]
    dt = keypoints.dtype
    missing = ~torch.isfinite(keypoints).all(-1)  # [B, F, 21]
    conf = torch.ones(B, F, NUM_KEYPOINTS, dtype=dt) if confidence is None else confidence.to(keypoints)
    conf = torch.where(missing, torch.zeros_like(conf), conf.clamp(0.0, 1.0))
    y = torch.where(missing.unsqueeze(-1), torch.zeros_like(keypoints), keypoints)
    if shape is None:
        shape = torch.zeros(B, hand.shape_dim, dtype=dt)
    shape = shape.to(keypoints).reshape(-1, hand.shape_dim).expand(B, -1)
    init_pose = None if init_pose is None else init_pose.cpu()
    init_trans = None if init_trans is None else init_trans.cpu()
    x0 = _initial_params(hand, y, conf, shape, init_pose, init_trans)  # [B, F, 51]

    lin = make_linearizer(kind, hand, y, conf, shape, limit_weight, prior_weight)
    W2 = smoothness_weights(hand, shape, smooth, kind) if smooth.active else np.zeros((B, _NP))
    x, it = levenberg_marquardt(lin, x0.double().numpy(), W2, smooth.order, iterations, tol, rtol)
    x = torch.as_tensor(x.reshape(B * F, _NP), dtype=dt)
    pose, trans = _unpack(x, hand)
    shape_n = shape.unsqueeze(1).expand(B, F, -1).reshape(B * F, -1)
    kp = hand.forward(pose, trans, shape_n).keypoints.reshape(B, F, NUM_KEYPOINTS, 3)
    dist = (kp - y).norm(dim=-1)
    err = (dist * conf).sum(-1) / conf.sum(-1).clamp_min(1e-12)
    res = FitResult(
        pose=pose.reshape(B, F, 16, 3).to(device),
        trans=trans.reshape(B, F, 3).to(device),
        shape=shape.clone().to(device),
        euler=x[:, 6:].reshape(B, F, 15, 3).to(device),
        keypoint_error=err.to(device),
        iterations=it,
    )
    if squeeze:
        res = FitResult(res.pose[0], res.trans[0], res.shape[0], res.euler[0], res.keypoint_error[0], it)
    return res


def difference_bands(F: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """The p-th difference operator Dᵖ [F − p, F] and the bands [F, p + 1] of DᵖᵀDᵖ
    (entry (f, d) = (DᵖᵀDᵖ)[f, f − d]); no differences (p = 0) when F ≤ p."""
    p = order if F > order else 0
    Dp = np.eye(F)
    for _ in range(p):
        Dp = Dp[1:] - Dp[:-1]
    M = Dp.T @ Dp
    bands = np.zeros((F, p + 1))
    for f in range(F):
        for d in range(min(p, f) + 1):
            bands[f, d] = M[f, f - d]
    return Dp, bands


def levenberg_marquardt(
    lin: Linearizer, x0: np.ndarray, W2: np.ndarray, order: int, iterations: int, tol: float, rtol: float
) -> tuple[np.ndarray, int]:
    """Minimise the frame-local terms of ``lin`` plus the smoothness Σ W² (Δᵖx)², per track.

    x0: [B, F, 51] start, W2: [B, 51] squared smoothness weights → (x [B, F, 51], iterations).
    Marquardt damping μ·diag(JᵀJ), per track; a step is kept only if it lowers that track's
    cost. Stops after ``iterations`` trials, when the largest step is below ``tol``, or when
    every track either took a step that lowered its cost by ≤ ``rtol`` (relative) or fits to
    numerical precision.
    """
    from gshoi.hand._fit_numba import band_solve

    B, F, n = x0.shape
    Dp, bands = difference_bands(F, order)
    smooth = bands.shape[1] > 1 and bool((W2 > 0).any())
    W2 = np.ascontiguousarray(W2 if smooth else np.zeros_like(W2))

    def smooth_terms(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # cost [B], gradient/2 [B, F, n]
        if not smooth:
            return np.zeros(B), np.zeros_like(x)
        dx = np.einsum("gf,bfi->bgi", Dp, x) * W2[:, None]
        return (dx * np.einsum("gf,bfi->bgi", Dp, x)).sum((1, 2)), np.einsum("gf,bgi->bfi", Dp, dx)

    def evaluate(x: np.ndarray):
        c, H, g = lin(x.reshape(B * F, n), True)
        sc, sg = smooth_terms(x)
        return c.reshape(B, F).sum(1) + sc, H.reshape(B, F, n, n), g.reshape(B, F, n) - sg

    x = x0.copy()
    cost, H, g = evaluate(x)
    mu = np.full(B, 1e-3)
    step = np.zeros_like(x)
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007 (it is reported)
        diag = np.clip(np.diagonal(H, axis1=-2, axis2=-1), 1e-9, None)  # [B, F, n]
        solved = np.ones(B, dtype=bool)
        for b in range(B):
            D = H[b].copy()
            D[:, np.arange(n), np.arange(n)] += mu[b] * diag[b]
            solved[b] = band_solve(D, W2[b], bands, np.ascontiguousarray(g[b]), step[b])
        step[~solved] = 0.0
        x_new = x + step
        cost_new, H_new, g_new = evaluate(x_new)
        ok = (cost_new < cost) & solved
        gain = (cost - cost_new) / np.maximum(cost, 1e-30)
        stalled = bool(((ok & (gain <= rtol)) | (cost <= 1e-16)).all())
        x[ok], H[ok], g[ok], cost[ok] = x_new[ok], H_new[ok], g_new[ok], cost_new[ok]
        mu = np.clip(np.where(ok, mu * 0.3, mu * 10.0), 1e-9, 1e9)
        if (solved.all() and float(np.abs(step).max()) < tol) or stalled:
            break
    return x, it


def _initial_params(
    hand: HandModel,
    y: Tensor,
    conf: Tensor,
    shape: Tensor,
    init_pose: Tensor | None,
    init_trans: Tensor | None,
) -> Tensor:
    """[B, F, 51] starting parameters: the warm start, or Kabsch on the palm + flat fingers."""
    B, F = y.shape[:2]
    if init_pose is not None:
        euler = hand.pose_to_euler(init_pose.to(y)).reshape(B, F, 45)
        go = init_pose.to(y)[..., 0, :]
        tr = init_trans.to(y) if init_trans is not None else torch.zeros(B, F, 3).to(y)
        return torch.cat([go, tr, euler], -1)
    palm = list(PALM_KEYPOINTS)
    rest = hand.rest_keypoints(shape)  # [B, 21, 3]
    src = rest[:, palm].unsqueeze(1).expand(B, F, -1, -1).reshape(B * F, len(palm), 3)
    dst = y[:, :, palm].reshape(B * F, len(palm), 3)
    w = conf[:, :, palm].reshape(B * F, len(palm)) + 1e-6
    R, _ = kabsch(src, dst, w)
    go = geo.matrix_to_axis_angle(R)
    pose = torch.zeros(B * F, 16, 3, dtype=y.dtype, device=y.device)
    pose[:, 0] = go
    shape_n = shape.unsqueeze(1).expand(B, F, -1).reshape(B * F, -1)
    kp0 = hand.forward(pose, None, shape_n).keypoints[:, palm]
    trans = ((dst - kp0) * w.unsqueeze(-1)).sum(1) / w.sum(1, keepdim=True)
    euler = torch.zeros(B * F, 45, dtype=y.dtype, device=y.device)
    return torch.cat([go, trans, euler], -1).reshape(B, F, _NP)


def measure_bone_lengths(keypoints: Tensor) -> Tensor:
    """keypoints: [..., F, 21, 3] → robust (median over valid frames) bone lengths [..., 20]."""
    par = list(KEYPOINT_PARENTS[1:])
    d = (keypoints[..., 1:, :] - keypoints[..., par, :]).norm(dim=-1)  # [..., F, 20]
    return torch.nanmedian(d, dim=-2).values


def calibrate_shape(
    hand: HandModel, keypoints: Tensor, *, iterations: int = 20, prior_weight: float = 1e-3
) -> Tensor:
    """Per-user shape from a few frames of tracked keypoints.

    keypoints: [F, 21, 3] (NaN = missing) → shape [S] whose bone lengths match the
    median measured ones. Solved by Gauss-Newton on the 20 bone lengths, so it works for
    any hand model; for OpenHand the first step is already exact in log space.
    """
    if keypoints.dim() != 3 or keypoints.shape[-2:] != (NUM_KEYPOINTS, 3):
        raise ShapeError(f"keypoints must be [F, 21, 3], got {tuple(keypoints.shape)}")
    target = measure_bone_lengths(keypoints)  # [20]
    valid = torch.isfinite(target)
    if int(valid.sum()) < 5:
        raise ShapeError("calibration needs at least 5 bones seen in some frame; got too few valid keypoints")
    target = torch.where(valid, target, torch.zeros_like(target))
    par = list(KEYPOINT_PARENTS[1:])

    def res(s: Tensor) -> Tensor:
        kp = hand.rest_keypoints(s.unsqueeze(0))[0]
        L = (kp[1:] - kp[par]).norm(dim=-1)
        r = torch.where(
            valid,
            torch.log(L.clamp_min(1e-6)) - torch.log(target.clamp_min(1e-6)),
            torch.zeros_like(L),
        )
        return torch.cat([r, prior_weight * s])

    s = torch.zeros(hand.shape_dim, dtype=keypoints.dtype, device=keypoints.device)
    for _ in range(iterations):
        r = res(s)
        J = torch.func.jacfwd(res)(s)
        step = torch.linalg.lstsq(J, -r.unsqueeze(-1)).solution.squeeze(-1)
        s = s + step
        if float(step.abs().max()) < 1e-8:
            break
    return s


def fit_track(
    hand: HandModel,
    joints: Tensor,
    track,
    smooth: Smoothness | None,
    iterations: int = 30,
    *,
    shape: Tensor | None = None,
):
    """A :class:`~gshoi.data.track.PoseTrack` of ``hand`` fitted to joints [F, 21, 3], warm-started
    from ``track``'s pose (its side, fps and ids are kept; its shape too unless ``shape`` [S] is
    given): the denoiser's pose fit."""
    from gshoi.data.track import PoseTrack

    shape = torch.as_tensor(track.shape if shape is None else shape).float()
    res = fit_pose(
        hand, torch.as_tensor(joints).float(), shape=shape, init_pose=track.pose.float(),
        init_trans=torch.as_tensor(track.trans).float(), smooth=smooth, iterations=iterations,
    )  # fmt: skip
    return PoseTrack.from_pose(
        hand, res.pose.detach(), res.trans.detach(), shape,
        object_id=track.object_id, fps=track.fps, hand_model=track.hand_model,
    )  # fmt: skip
