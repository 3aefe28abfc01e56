"""Numba kernel of the retargeter's warm-started solve. Import only through :mod:`hardware.retarget`.

:func:`solve_warm` runs, for one frame, the same projected Levenberg-Marquardt iteration as
:func:`hardware.robots.ik.projected_lm` on the same residuals as
``LeapRetargeter._residuals`` (fingertips, second vectors, thumb → fingertip pairs, the pull
towards the previous solution), with the serial-chain forward kinematics and analytic Jacobian of
:meth:`hardware.robots.chain.ChainHand.points_and_jacobian` written out as loops. The numpy code
stays the reference (``LeapRetargeter(solver="numpy")``); tests check that both agree.

Why: the numpy version spends ~3 ms per frame in about a hundred tiny array operations (each a
few µs of interpreter and dispatch overhead, and each a chance to lose the GIL to another
thread); this kernel does the same arithmetic in ~0.05 ms.

The normal equations (N × N, N = 16 for the LEAP hand) are solved by Gaussian elimination with
partial pivoting, as LAPACK's ``gesv`` (what ``np.linalg.solve`` calls) does.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# Not nogil: the kernel is ~0.05 ms, and releasing the GIL would let another thread (the tracker
# reader) take it, and the control thread would then wait for that thread to give it back.
_jit = nb.njit(cache=True, error_model="numpy")


@_jit
def chain_points(q, perm, points, axes, tips, pts_out, ax_out):
    """Forward kinematics of every chain.

    q [N]; perm [C, J] (index into q of each chain's joints); points, axes [C, J, 3] (rest joint
    points and axes); tips [C, 3] (rest fingertips) → pts_out [C, J + 1, 3] (joint points, then
    the fingertip) and ax_out [C, J, 3] (joint axes), palm frame.
    """
    C, J = perm.shape
    R = np.empty((3, 3))
    cum_R = np.empty((3, 3))
    tmp = np.empty((3, 3))
    t = np.empty(3)
    cum_t = np.empty(3)
    for c in range(C):
        for k in range(J):
            th = q[perm[c, k]]
            s, co = math.sin(th), math.cos(th)
            x, y, z = axes[c, k, 0], axes[c, k, 1], axes[c, k, 2]
            v = 1.0 - co
            # R = I + s K + (1 - cos) K², K the cross-product matrix of the (unit) axis
            R[0, 0] = 1.0 + v * (-(y * y) - z * z)
            R[1, 1] = 1.0 + v * (-(x * x) - z * z)
            R[2, 2] = 1.0 + v * (-(x * x) - y * y)
            R[0, 1] = -s * z + v * x * y
            R[1, 0] = s * z + v * x * y
            R[0, 2] = s * y + v * x * z
            R[2, 0] = -s * y + v * x * z
            R[1, 2] = -s * x + v * y * z
            R[2, 1] = s * x + v * y * z
            p0, p1, p2 = points[c, k, 0], points[c, k, 1], points[c, k, 2]
            for i in range(3):  # rotation about the line through the joint point
                t[i] = points[c, k, i] - (R[i, 0] * p0 + R[i, 1] * p1 + R[i, 2] * p2)
            if k == 0:
                for i in range(3):
                    pts_out[c, 0, i] = points[c, 0, i]
                    ax_out[c, 0, i] = axes[c, 0, i]
                    cum_t[i] = t[i]
                    for m in range(3):
                        cum_R[i, m] = R[i, m]
                continue
            for i in range(3):
                pts_out[c, k, i] = cum_R[i, 0] * p0 + cum_R[i, 1] * p1 + cum_R[i, 2] * p2 + cum_t[i]
                ax_out[c, k, i] = cum_R[i, 0] * x + cum_R[i, 1] * y + cum_R[i, 2] * z
            for i in range(3):
                cum_t[i] = cum_R[i, 0] * t[0] + cum_R[i, 1] * t[1] + cum_R[i, 2] * t[2] + cum_t[i]
            for i in range(3):
                for m in range(3):
                    tmp[i, m] = cum_R[i, 0] * R[0, m] + cum_R[i, 1] * R[1, m] + cum_R[i, 2] * R[2, m]
            for i in range(3):
                for m in range(3):
                    cum_R[i, m] = tmp[i, m]
        for i in range(3):
            pts_out[c, J, i] = (
                cum_R[i, 0] * tips[c, 0] + cum_R[i, 1] * tips[c, 1] + cum_R[i, 2] * tips[c, 2] + cum_t[i]
            )


@_jit
def _point_jac(c, p, perm, pts, ax, out, sign, weight, row):
    """Add ``sign · weight · d pts[c, p] / d q`` into out[row : row + 3, :]."""
    J = perm.shape[1]
    for j in range(min(p, J)):  # joint j moves the points distal to it
        a0, a1, a2 = ax[c, j, 0], ax[c, j, 1], ax[c, j, 2]
        d0 = pts[c, p, 0] - pts[c, j, 0]
        d1 = pts[c, p, 1] - pts[c, j, 1]
        d2 = pts[c, p, 2] - pts[c, j, 2]
        col = perm[c, j]
        f = sign * weight
        out[row, col] += f * (a1 * d2 - a2 * d1)
        out[row + 1, col] += f * (a2 * d0 - a0 * d2)
        out[row + 2, col] += f * (a0 * d1 - a1 * d0)


@_jit
def residuals(q, anchor, lam, perm, points, axes, tips, tgt_tips, tip_w, vec_pt, tgt_vecs, vec_w,
              thumb, pairs, tgt_pairs, pair_w, pts, ax, r, Jm):  # fmt: skip
    """Residuals r [R] and Jacobian Jm [R, N] at q, in ``LeapRetargeter._residuals``' layout:
    tips (3C), then second vectors (3C, when ``vec_w`` is not empty), then pairs (3F, when
    ``pairs`` is not empty), then ``lam · (q − anchor)`` (N, when ``lam`` > 0)."""
    C, J = perm.shape
    N = q.shape[0]
    chain_points(q, perm, points, axes, tips, pts, ax)
    Jm[:, :] = 0.0
    row = 0
    for c in range(C):
        w = tip_w[c]
        for i in range(3):
            r[row + i] = w * (pts[c, J, i] - tgt_tips[c, i])
        _point_jac(c, J, perm, pts, ax, Jm, 1.0, w, row)
        row += 3
    if vec_w.shape[0] > 0:
        for c in range(C):
            w = vec_w[c]
            a, b = vec_pt[c, 0], vec_pt[c, 1]
            for i in range(3):
                r[row + i] = w * (pts[c, b, i] - pts[c, a, i] - tgt_vecs[c, i])
            _point_jac(c, b, perm, pts, ax, Jm, 1.0, w, row)
            _point_jac(c, a, perm, pts, ax, Jm, -1.0, w, row)
            row += 3
    for f in range(pairs.shape[0]):
        w = pair_w[f]
        c = pairs[f]
        for i in range(3):
            r[row + i] = w * (pts[c, J, i] - pts[thumb, J, i] - tgt_pairs[f, i])
        _point_jac(c, J, perm, pts, ax, Jm, 1.0, w, row)
        _point_jac(thumb, J, perm, pts, ax, Jm, -1.0, w, row)
        row += 3
    if lam > 0:
        for n in range(N):
            r[row + n] = lam * (q[n] - anchor[n])
            Jm[row + n, n] = lam
        row += N


@_jit
def _gauss_solve(A, b, x):
    """x = A⁻¹ b by Gaussian elimination with partial pivoting (A and b are overwritten)."""
    n = b.shape[0]
    for k in range(n):
        p = k
        best = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > best:
                best, p = abs(A[i, k]), i
        if p != k:
            for m in range(n):
                A[k, m], A[p, m] = A[p, m], A[k, m]
            b[k], b[p] = b[p], b[k]
        piv = A[k, k]
        for i in range(k + 1, n):
            f = A[i, k] / piv
            if f != 0.0:
                for m in range(k, n):
                    A[i, m] -= f * A[k, m]
                b[i] -= f * b[k]
    for k in range(n - 1, -1, -1):
        s = b[k]
        for m in range(k + 1, n):
            s -= A[k, m] * x[m]
        x[k] = s / A[k, k]


@_jit
def solve_warm(q0, anchor, lam, lo, hi, iterations, damping, tolerance, perm, points, axes, tips,
               tgt_tips, tip_w, vec_pt, tgt_vecs, vec_w, thumb, pairs, tgt_pairs, pair_w,
               q_out, tips_out):  # fmt: skip
    """Projected LM (as :func:`hardware.robots.ik.projected_lm` for one problem) from q0 [N].

    Writes the solution into q_out [N] and its fingertips into tips_out [C, 3]; returns
    (cost ‖r‖², iterations used).
    """
    C, J = perm.shape
    N = q0.shape[0]
    R = 3 * C + (3 * C if vec_w.shape[0] > 0 else 0) + 3 * pairs.shape[0] + (N if lam > 0 else 0)
    pts = np.empty((C, J + 1, 3))
    ax = np.empty((C, J, 3))
    r, r_new = np.empty(R), np.empty(R)
    Jm, J_new = np.empty((R, N)), np.empty((R, N))
    q, q_new = np.empty(N), np.empty(N)
    g, free, step = np.empty(N), np.empty(N), np.empty(N)
    A = np.empty((N, N))
    for n in range(N):
        q[n] = min(max(q0[n], lo[n]), hi[n])
    residuals(q, anchor, lam, perm, points, axes, tips, tgt_tips, tip_w, vec_pt, tgt_vecs, vec_w,
              thumb, pairs, tgt_pairs, pair_w, pts, ax, r, Jm)  # fmt: skip
    cost = 0.0
    for i in range(R):
        cost += r[i] * r[i]
    lm = damping
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007
        for n in range(N):
            s = 0.0
            for i in range(R):
                s += Jm[i, n] * r[i]
            g[n] = s
        for n in range(N):
            for m in range(n, N):
                s = 0.0
                for i in range(R):
                    s += Jm[i, n] * Jm[i, m]
                A[n, m] = s
                A[m, n] = s
        for n in range(N):
            frozen = (q[n] <= lo[n] + 1e-9 and g[n] > 0) or (q[n] >= hi[n] - 1e-9 and g[n] < 0)
            free[n] = 0.0 if frozen else 1.0
        for n in range(N):
            diag = A[n, n]
            for m in range(N):
                A[n, m] *= free[n] * free[m]
            A[n, n] += lm * diag + 1e-12 + (1.0 - free[n])
            g[n] *= free[n]
        _gauss_solve(A, g, step)
        moved = 0.0
        for n in range(N):
            q_new[n] = min(max(q[n] - step[n], lo[n]), hi[n])
            moved = max(moved, abs(q_new[n] - q[n]))
        residuals(q_new, anchor, lam, perm, points, axes, tips, tgt_tips, tip_w, vec_pt, tgt_vecs,
                  vec_w, thumb, pairs, tgt_pairs, pair_w, pts, ax, r_new, J_new)  # fmt: skip
        cost_new = 0.0
        for i in range(R):
            cost_new += r_new[i] * r_new[i]
        better = cost_new < cost
        flat = abs(cost - cost_new) <= 1e-7 * cost + 1e-16
        if better:
            q[:] = q_new
            r[:] = r_new
            Jm[:, :] = J_new
            cost = cost_new
            lm = max(lm * 0.3, 1e-9)
        else:
            lm = lm * 10.0
        if (better and moved < tolerance) or flat or lm > 1e8:
            break
    q_out[:] = q
    chain_points(q, perm, points, axes, tips, pts, ax)
    tips_out[:, :] = pts[:, J, :]
    return cost, it
