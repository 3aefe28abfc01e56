"""Numba kernels of the window pose fit. Import only through :mod:`gshoi.hand.fit`.

:func:`linearize` gives, for every frame of a batch, the 51 × 51 normal equations of the
frame's keypoint, limit and prior terms with the analytic Jacobian of the streaming IK
(:mod:`gshoi.hand._stream_ik_numba`: the same forward kinematics, joint axes, Jacobian and
normal-equation accumulation). Only the parameterisation of the global rotation differs:
``fit_pose`` keeps it as an axis-angle vector θ updated additively, so the Jacobian's three
world-rotation columns (``ω``) are mapped by the left Jacobian of SO(3), ``ω = J_l(θ) dθ``.

:func:`band_solve` solves the whole window's system: the frames' blocks plus the temporal
smoothness, which couples each parameter with itself up to ``p`` frames away (p = 1 for a
first-difference penalty, 2 for a second-difference one), by a block-banded Cholesky
factorisation whose cost is linear in the number of frames.
"""

from __future__ import annotations

import math

import numpy as np

from gshoi.hand._stream_ik_numba import (
    NP,
    _chol,
    _frame_cost,
    _jit,
    forward,
    joint_axes,
    keypoint_jacobian,
    normal_equations,
    rodrigues,
    so3_series,
)


@_jit
def left_jacobian(w, out):
    """Left Jacobian of SO(3) at rotation vector w [3]: out [3, 3] with exp(w + dw) ≈ exp(out dw) exp(w)."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    if th < 1e-4:
        a = 0.5 - th2 / 24.0  # (1 − cos θ) / θ²
        b = 1.0 / 6.0 - th2 / 120.0  # (θ − sin θ) / θ³
    else:
        a = (1.0 - math.cos(th)) / th2
        b = (th - math.sin(th)) / (th2 * th)
    so3_series(w, a, b, out)


@_jit
def linearize(
    x, y, w, track, wl, wp, lo, hi, parent, rel, A0, p0, off, tip_joint, tip_off, kp_src, chain,
    want_jac, H_out, g_out, cost_out, kp_out,
):  # fmt: skip
    """Per-frame cost and (if ``want_jac``) normal equations at parameters x.

    x [N, 51] (axis-angle global orientation, translation, 15 × 3 Euler angles); y [N, 21, 3]
    targets (zeros where missing), w [N, 21] weights; track [N] int64 the track of each frame,
    which selects its shape-dependent constants p0 [B, 3], off [B, 16, 3], tip_off [B, 5, 3];
    the other constants as :func:`~gshoi.hand._stream_ik_numba.forward`. Writes cost_out [N]
    (keypoint + limit + prior cost), kp_out [N, 21, 3] and, if ``want_jac``, H_out
    [N, 51, 51] (JᵀJ, symmetric) and g_out [N, 51] (−Jᵀr).
    """
    N = x.shape[0]
    Q = np.empty((16, 3, 3))
    M = np.empty((16, 3, 3))
    t = np.empty((16, 3))
    m21 = np.empty((21, 3))
    kp = np.empty((21, 3))
    axes = np.zeros((16, 3, 3))
    J = np.empty((21, 3, 15))
    Jl = np.empty((3, 3))
    R = np.empty((3, 3))
    e = np.empty((15, 3))
    cols = np.empty(15, dtype=np.int64)
    tmp3 = np.empty(3)
    tmp33 = np.empty((3, 3))
    z3 = np.zeros(3)
    z33 = np.eye(3)
    z153 = np.zeros((15, 3))
    for n in range(N):
        b = track[n]
        rodrigues(x[n, 0:3], R)
        for j in range(15):
            for a in range(3):
                e[j, a] = x[n, 6 + 3 * j + a]
        tr = x[n, 3:6]
        forward(R, tr, e, parent, rel, A0, p0[b], off[b], tip_joint, tip_off[b], kp_src, Q, M, t, m21, kp)
        cost_out[n] = _frame_cost(kp, R, tr, e, y[n], w[n], z33, z3, z153, 0.0, wl, wp, lo, hi, tmp3, tmp33)
        kp_out[n] = kp
        if not want_jac:
            continue
        joint_axes(M, Q, e, axes)
        keypoint_jacobian(kp, t, axes, chain, J)
        left_jacobian(x[n, 0:3], Jl)
        for i in range(21):  # world-rotation columns → axis-angle columns: J_ω J_l
            for d in range(3):
                c0, c1, c2 = J[i, d, 0], J[i, d, 1], J[i, d, 2]
                for c in range(3):
                    J[i, d, c] = c0 * Jl[0, c] + c1 * Jl[1, c] + c2 * Jl[2, c]
        H = H_out[n]
        normal_equations(kp, y[n], w[n], J, chain, e, lo, hi, wl, wp, cols, H, g_out[n])
        for i in range(NP):
            for j in range(i):
                H[i, j] = H[j, i]


@_jit
def _tri_inverse(L, out):
    """Inverse of a lower-triangular L [n, n] into out (lower triangular)."""
    n = L.shape[0]
    out[:] = 0.0
    for j in range(n):
        out[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            s = 0.0
            for k in range(j, i):
                s += L[i, k] * out[k, j]
            out[i, j] = -s / L[i, i]


@_jit
def band_solve(D, W2, bands, g, x) -> bool:
    """Solve one window's system A x = g by block-banded Cholesky; False if A is not SPD.

    A has diagonal blocks ``D[f] + bands[f, 0] diag(W2)`` and off-diagonal blocks
    ``A[f, f − d] = bands[f, d] diag(W2)`` for d = 1 … p: D [F, n, n] the frames' blocks,
    W2 [n] the squared smoothness weights, bands [F, p + 1] the bands of DᵖᵀDᵖ (Dᵖ the p-th
    difference operator over frames), g [F, n] → x [F, n].
    """
    F, n = g.shape
    p = bands.shape[1] - 1
    L = np.zeros((F, p + 1, n, n))  # L[f, d] = block (f, f − d) of the Cholesky factor
    Li = np.empty((F, n, n))  # inverses of the diagonal blocks
    S = np.empty((n, n))
    for f in range(F):
        for d in range(p, 0, -1):
            k = f - d
            if k < 0:
                continue
            X = np.zeros((n, n))
            for i in range(n):
                X[i, i] = bands[f, d] * W2[i]
            for m in range(max(f - p, 0), k):  # frames coupled with both f and k
                X -= np.dot(L[f, f - m], L[k, k - m].T)
            L[f, d] = np.dot(X, Li[k].T)
        S[:] = D[f]
        for i in range(n):
            S[i, i] += bands[f, 0] * W2[i]
        for d in range(1, p + 1):
            if f - d >= 0:
                S -= np.dot(L[f, d], L[f, d].T)
        if not _chol(S):
            return False
        for i in range(n):
            for j in range(i + 1, n):
                S[i, j] = 0.0
        L[f, 0] = S
        _tri_inverse(S, Li[f])
    z = np.empty((F, n))
    for f in range(F):
        r = g[f].copy()
        for d in range(1, p + 1):
            if f - d >= 0:
                r -= np.dot(L[f, d], z[f - d])
        z[f] = np.dot(Li[f], r)
    for f in range(F - 1, -1, -1):
        r = z[f].copy()
        for d in range(1, p + 1):
            if f + d < F:
                r -= np.dot(L[f + d, d].T, x[f + d])
        x[f] = np.dot(Li[f].T, r)
    return True
