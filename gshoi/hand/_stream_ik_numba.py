"""Numba kernels of the streaming IK solver. Import only through :mod:`gshoi.hand.stream_ik`.

One call of :func:`solve_frame` runs the whole Levenberg-Marquardt loop of one frame:
OpenHand's forward kinematics (the same chain as :meth:`gshoi.hand.openhand.OpenHand.forward`,
on float64 constants taken from the model), the analytic Jacobian, the 51 × 51 normal
equations and their block (Schur complement) Cholesky solve.

Parameters of a frame: the global rotation ``R`` (updated on the manifold, ``R ← exp(δ) R``,
so the first three Jacobian columns are world-frame rotations about the wrist), the wrist
translation and the 15 × 3 bone-local Euler angles (intrinsic ``Rx(twist) Ry(abd.) Rz(flex.)``).

Analytic Jacobian. A keypoint ``p`` moves under

* a global rotation about world axis ``e_j`` by ``e_j × (p − t₀)`` (``t₀`` the wrist);
* a translation by the identity;
* Euler angle ``a`` of joint ``k`` (at ``t_k``) by ``u × (p − t_k)``, where ``u`` is the
  angle's rotation axis in the world: with ``M = Q_parent · rel_k`` (the joint's frame
  before its own rotation), twist turns about ``M e_x``, abduction about ``M Rx(twist) e_y``
  and flexion about ``Q_k e_z`` (``Q_k = M Rx Ry Rz``).

Each keypoint depends on the 6 global columns and on at most 3 joints (9 columns) of its own
finger, so the normal equations are accumulated from 21 × 3 rows of 15 entries (upper
triangle only), and they form an arrow matrix that :func:`_arrow_solve` solves by
eliminating the five finger blocks.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_jit = nb.njit(cache=True, nogil=True, error_model="numpy")  # nogil: a tracker thread keeps running

NP = 51  # parameters per frame: global rotation (3), translation (3), Euler angles (45)


@_jit
def rodrigues(w, out):
    """Rotation vector w [3] → rotation matrix out [3, 3] (Taylor-safe at zero)."""
    th2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    th = math.sqrt(th2)
    if th < 1e-4:
        k1 = 1.0 - th2 / 6.0
        k2 = 0.5 - th2 / 24.0
    else:
        k1 = math.sin(th) / th
        k2 = (1.0 - math.cos(th)) / th2
    so3_series(w, k1, k2, out)


@_jit
def so3_series(w, a, b, out):
    """out [3, 3] = I + a [w]× + b [w]×² for w [3]: the form of exp (Rodrigues) and of the left
    Jacobian of SO(3), which differ only in the coefficients a, b."""
    x, y, z = w[0], w[1], w[2]
    out[0, 0] = 1.0 - b * (y * y + z * z)
    out[1, 1] = 1.0 - b * (x * x + z * z)
    out[2, 2] = 1.0 - b * (x * x + y * y)
    out[0, 1] = -a * z + b * x * y
    out[1, 0] = a * z + b * x * y
    out[0, 2] = a * y + b * x * z
    out[2, 0] = -a * y + b * x * z
    out[1, 2] = -a * x + b * y * z
    out[2, 1] = a * x + b * y * z


@_jit
def log_rot(R, out):
    """Rotation matrix R [3, 3] → rotation vector out [3], angle in [0, π] (via a quaternion)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        qw = 0.25 * s
        qx = (R[2, 1] - R[1, 2]) / s
        qy = (R[0, 2] - R[2, 0]) / s
        qz = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2.0
        qw = (R[2, 1] - R[1, 2]) / s
        qx = 0.25 * s
        qy = (R[0, 1] + R[1, 0]) / s
        qz = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2.0
        qw = (R[0, 2] - R[2, 0]) / s
        qx = (R[0, 1] + R[1, 0]) / s
        qy = 0.25 * s
        qz = (R[1, 2] + R[2, 1]) / s
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2.0
        qw = (R[1, 0] - R[0, 1]) / s
        qx = (R[0, 2] + R[2, 0]) / s
        qy = (R[1, 2] + R[2, 1]) / s
        qz = 0.25 * s
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    n = math.sqrt(qx * qx + qy * qy + qz * qz)
    if n < 1e-12:
        scale = 2.0  # angle ≈ 2n, axis · angle ≈ 2 (qx, qy, qz)
    else:
        scale = 2.0 * math.atan2(n, qw) / n
    out[0] = qx * scale
    out[1] = qy * scale
    out[2] = qz * scale


@_jit
def euler_xyz(a, b, c, out):
    """Intrinsic Euler angles → out [3, 3] = Rx(a) @ Ry(b) @ Rz(c)."""
    ca, sa = math.cos(a), math.sin(a)
    cb, sb = math.cos(b), math.sin(b)
    cc, sc = math.cos(c), math.sin(c)
    out[0, 0] = cb * cc
    out[0, 1] = -cb * sc
    out[0, 2] = sb
    out[1, 0] = sa * sb * cc + ca * sc
    out[1, 1] = -sa * sb * sc + ca * cc
    out[1, 2] = -sa * cb
    out[2, 0] = -ca * sb * cc + sa * sc
    out[2, 1] = ca * sb * sc + sa * cc
    out[2, 2] = ca * cb


@_jit
def _matmul3(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@_jit
def forward(R, trans, euler, parent, rel, A0, p0, off, tip_joint, tip_off, kp_src, Q, M, t, m21, kp):
    """Forward kinematics of one hand, in place.

    R [3, 3] global rotation, trans [3], euler [15, 3]; constants (see ``stream_ik._Constants``);
    outputs: Q [16, 3, 3] posed joint frames, M [16, 3, 3] each joint's frame before its own
    rotation, t [16, 3] joint centres, m21 [21, 3] MANO+tips points, kp [21, 3] MediaPipe keypoints.
    """
    L = np.empty((3, 3))
    _matmul3(R, A0, Q[0])
    for d in range(3):
        t[0, d] = p0[d] + trans[d]
        m21[0, d] = t[0, d]
    for k in range(1, 16):
        par = parent[k]
        _matmul3(Q[par], rel[k], M[k])
        euler_xyz(euler[k - 1, 0], euler[k - 1, 1], euler[k - 1, 2], L)
        _matmul3(M[k], L, Q[k])
        for d in range(3):
            t[k, d] = (
                t[par, d] + Q[par, d, 0] * off[k, 0] + Q[par, d, 1] * off[k, 1] + Q[par, d, 2] * off[k, 2]
            )
            m21[k, d] = t[k, d]
    for f in range(5):
        k = tip_joint[f]
        for d in range(3):
            m21[16 + f, d] = (
                t[k, d] + Q[k, d, 0] * tip_off[f, 0] + Q[k, d, 1] * tip_off[f, 1] + Q[k, d, 2] * tip_off[f, 2]
            )
    for i in range(21):
        for d in range(3):
            kp[i, d] = m21[kp_src[i], d]


@_jit
def joint_axes(M, Q, euler, axes):
    """World rotation axes of each joint's three Euler angles: axes [16, 3 (angle), 3 (xyz)]."""
    for k in range(1, 16):
        ca, sa = math.cos(euler[k - 1, 0]), math.sin(euler[k - 1, 0])
        for d in range(3):
            axes[k, 0, d] = M[k, d, 0]
            axes[k, 1, d] = M[k, d, 1] * ca + M[k, d, 2] * sa
            axes[k, 2, d] = Q[k, d, 2]


@_jit
def keypoint_jacobian(kp, t, axes, chain, J):
    """J [21, 3, 15]: d keypoint / d (global rotation 3, translation 3, up to 3 joints × 3 angles).

    chain [21, 3]: the joints (MANO order, −1 = none) whose angles move each keypoint; local
    column 6 + 3 s + a is angle a of chain[i, s].
    """
    J[:] = 0.0
    for i in range(21):
        vx, vy, vz = kp[i, 0] - t[0, 0], kp[i, 1] - t[0, 1], kp[i, 2] - t[0, 2]
        # e_j × v
        J[i, 1, 0], J[i, 2, 0] = -vz, vy
        J[i, 0, 1], J[i, 2, 1] = vz, -vx
        J[i, 0, 2], J[i, 1, 2] = -vy, vx
        J[i, 0, 3] = 1.0
        J[i, 1, 4] = 1.0
        J[i, 2, 5] = 1.0
        for s in range(3):
            k = chain[i, s]
            if k < 0:
                continue
            rx, ry, rz = kp[i, 0] - t[k, 0], kp[i, 1] - t[k, 1], kp[i, 2] - t[k, 2]
            for a in range(3):
                ux, uy, uz = axes[k, a, 0], axes[k, a, 1], axes[k, a, 2]
                c = 6 + 3 * s + a
                J[i, 0, c] = uy * rz - uz * ry
                J[i, 1, c] = uz * rx - ux * rz
                J[i, 2, c] = ux * ry - uy * rx


@_jit
def normal_equations(kp, y, w, J, chain, euler, lo, hi, wl, wp, cols, H, g):
    """H = JᵀJ (upper triangle), g = −Jᵀr of a frame's keypoint, limit and prior terms.

    kp [21, 3] FK keypoints, y [21, 3] targets, w [21] weights (0 = missing), J [21, 3, 15]
    from :func:`keypoint_jacobian`, euler [15, 3] with limits lo, hi [15, 3] and weights wl
    (limits), wp (flat-hand prior); cols [15] int64 scratch. H [51, 51] and g [51] are
    overwritten. Shared by :func:`solve_frame` and the window fit (``_fit_numba``).
    """
    H[:] = 0.0
    g[:] = 0.0
    for i in range(21):
        wi = w[i]
        if wi <= 0.0:
            continue
        for c in range(6):
            cols[c] = c
        for s in range(3):
            k = chain[i, s]
            for a in range(3):
                cols[6 + 3 * s + a] = 6 + 3 * (k - 1) + a if k > 0 else -1
        for d in range(3):
            r = kp[i, d] - y[i, d]
            for u in range(15):
                cu = cols[u]
                ju = J[i, d, u]
                if cu < 0 or ju == 0.0:
                    continue
                g[cu] -= wi * ju * r
                wju = wi * ju
                for v in range(u, 15):  # upper triangle: local columns increase with cols
                    cv = cols[v]
                    if cv < 0:
                        continue
                    H[cu, cv] += wju * J[i, d, v]
    for j in range(15):
        for a in range(3):
            c = 6 + 3 * j + a
            e = euler[j, a]
            if e < lo[j, a]:
                H[c, c] += wl * wl
                g[c] += wl * wl * (lo[j, a] - e)
            elif e > hi[j, a]:
                H[c, c] += wl * wl
                g[c] -= wl * wl * (e - hi[j, a])
            H[c, c] += wp * wp
            g[c] -= wp * wp * e


@_jit
def _frame_cost(kp, R, trans, euler, y, w, pR, pt, pe, ws, wl, wp, lo, hi, tmp3, tmp33):
    """The frame's objective (see ``stream_ik``); tmp3 [3], tmp33 [3, 3] are scratch."""
    c = 0.0
    for i in range(21):
        if w[i] > 0.0:
            dx, dy, dz = kp[i, 0] - y[i, 0], kp[i, 1] - y[i, 1], kp[i, 2] - y[i, 2]
            c += w[i] * (dx * dx + dy * dy + dz * dz)
    for j in range(15):
        for a in range(3):
            e = euler[j, a]
            v = 0.0
            if e < lo[j, a]:
                v = lo[j, a] - e
            elif e > hi[j, a]:
                v = e - hi[j, a]
            c += wl * wl * v * v + wp * wp * e * e
            if ws > 0.0:
                de = e - pe[j, a]
                c += ws * ws * de * de
    if ws > 0.0:
        for d in range(3):
            c += ws * ws * (trans[d] - pt[d]) ** 2
        _rel_rotation(R, pR, tmp33, tmp3)
        c += ws * ws * (tmp3[0] ** 2 + tmp3[1] ** 2 + tmp3[2] ** 2)
    return c


@_jit
def _rel_rotation(R, pR, tmp33, out):
    """out [3] = log(R · pRᵀ): the world-frame rotation from the previous global pose to R."""
    for i in range(3):
        for j in range(3):
            tmp33[i, j] = R[i, 0] * pR[j, 0] + R[i, 1] * pR[j, 1] + R[i, 2] * pR[j, 2]
    log_rot(tmp33, out)


@_jit
def _chol(A) -> bool:
    """In-place lower Cholesky factor of a symmetric positive definite A [n, n]; False if not SPD."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    return True


@_jit
def _chol_solve_col(L, X, c):
    """Solve L Lᵀ x = X[:, c] in place (L from :func:`_chol`)."""
    n = L.shape[0]
    for i in range(n):
        s = X[i, c]
        for k in range(i):
            s -= L[i, k] * X[k, c]
        X[i, c] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = X[i, c]
        for k in range(i + 1, n):
            s -= L[k, i] * X[k, c]
        X[i, c] = s / L[i, i]


@_jit
def _arrow_solve(H, g, x, Dt, Xf, S, rhs) -> bool:
    """Solve H x = g for the frame's normal equations, reading only H's upper triangle.

    H is an arrow matrix: the 6 global columns couple with everything, but the five fingers'
    9-column blocks (Euler columns 6 + 9 f …, MANO joints 1–3, 4–6, 7–9, 10–12, 13–15) do not
    couple with each other. Eliminating the finger blocks (Schur complement onto the global
    6 × 6) costs a fifth of a dense 51 × 51 Cholesky. Scratch: Dt [9, 9], Xf [5, 9, 7],
    S [6, 6], rhs [6]. False when a block is not positive definite (x untouched).
    """
    for i in range(6):
        rhs[i] = g[i]
        for j in range(6):
            S[i, j] = H[min(i, j), max(i, j)]
    for f in range(5):
        o = 6 + 9 * f
        for a in range(9):
            for b in range(9):
                Dt[a, b] = H[o + min(a, b), o + max(a, b)]
            for c in range(6):
                Xf[f, a, c] = H[c, o + a]  # B_fᵀ
            Xf[f, a, 6] = g[o + a]
        if not _chol(Dt):
            return False
        for c in range(7):
            _chol_solve_col(Dt, Xf[f], c)
        for i in range(6):  # S −= B_f D_f⁻¹ B_fᵀ, rhs −= B_f D_f⁻¹ g_f
            for j in range(7):
                s = 0.0
                for m in range(9):
                    s += H[i, o + m] * Xf[f, m, j]
                if j < 6:
                    S[i, j] -= s
                else:
                    rhs[i] -= s
    if not _chol(S):
        return False
    for i in range(6):  # L z = rhs, Lᵀ x = z
        s = rhs[i]
        for k in range(i):
            s -= S[i, k] * x[k]
        x[i] = s / S[i, i]
    for i in range(5, -1, -1):
        s = x[i]
        for k in range(i + 1, 6):
            s -= S[k, i] * x[k]
        x[i] = s / S[i, i]
    for f in range(5):
        o = 6 + 9 * f
        for m in range(9):
            s = Xf[f, m, 6]
            for j in range(6):
                s -= Xf[f, m, j] * x[j]
            x[o + m] = s
    return True


@_jit
def solve_frame(
    R, trans, euler, y, w, pR, pt, pe, ws, wl, wp, lo, hi, iterations, tol, rtol, mu,
    parent, rel, A0, p0, off, tip_joint, tip_off, kp_src, chain, kp_out, pose_out,
):  # fmt: skip
    """Levenberg-Marquardt on one frame from (R [3,3], trans [3], euler [15,3]), updated in place.

    y [21, 3] targets (zeros where missing), w [21] weights (0 = missing); pR, pt, pe the
    previous solution and ws the temporal weight (0: no temporal term); wl, wp the limit and
    prior weights; lo, hi [15, 3] limits. Stops after ``iterations`` trials, or when the
    largest step is below ``tol``, or an accepted step lowers the cost by ≤ ``rtol``
    (relative) — fit_pose's rules. Writes the fitted keypoints kp_out [21, 3] and the pose
    pose_out [16, 3] (axis-angle, OpenHand's format).

    Returns (cost, mean weighted keypoint distance in m, trials).
    """
    Q = np.empty((16, 3, 3))
    M = np.empty((16, 3, 3))
    t = np.empty((16, 3))
    m21 = np.empty((21, 3))
    kp = np.empty((21, 3))
    axes = np.zeros((16, 3, 3))
    J = np.empty((21, 3, 15))
    H = np.empty((NP, NP))
    g = np.empty(NP)
    step = np.empty(NP)
    cols = np.empty(15, dtype=np.int64)
    R_new = np.empty((3, 3))
    dR = np.empty((3, 3))
    t_new = np.empty(3)
    e_new = np.empty((15, 3))
    tmp3 = np.empty(3)
    tmp33 = np.empty((3, 3))
    Dt = np.empty((9, 9))
    Xf = np.empty((5, 9, 7))
    S = np.empty((6, 6))
    rhs = np.empty(6)
    # State at the current point: its forward kinematics are kept in Q, M, t, kp.
    forward(R, trans, euler, parent, rel, A0, p0, off, tip_joint, tip_off, kp_src, Q, M, t, m21, kp)
    cost = _frame_cost(kp, R, trans, euler, y, w, pR, pt, pe, ws, wl, wp, lo, hi, tmp3, tmp33)
    it = 0
    need_jac = True
    for it in range(1, iterations + 1):  # noqa: B007
        if need_jac:
            joint_axes(M, Q, euler, axes)
            keypoint_jacobian(kp, t, axes, chain, J)
            need_jac = False
        normal_equations(kp, y, w, J, chain, euler, lo, hi, wl, wp, cols, H, g)
        if ws > 0.0:
            for j in range(15):
                for a in range(3):
                    c = 6 + 3 * j + a
                    H[c, c] += ws * ws
                    g[c] -= ws * ws * (euler[j, a] - pe[j, a])
            _rel_rotation(R, pR, tmp33, tmp3)
            for d in range(3):
                H[d, d] += ws * ws
                g[d] -= ws * ws * tmp3[d]
                H[3 + d, 3 + d] += ws * ws
                g[3 + d] -= ws * ws * (trans[d] - pt[d])
        for c in range(NP):  # Marquardt damping: mu · diag(JᵀJ)
            H[c, c] += mu * max(H[c, c], 1e-9)
        if not _arrow_solve(H, g, step, Dt, Xf, S, rhs):
            mu = min(mu * 10.0, 1e9)
            continue
        # Candidate: R ← exp(δ) R, translation and angles additive.
        rodrigues(step[:3], dR)
        _matmul3(dR, R, R_new)
        biggest = 0.0
        for d in range(3):
            t_new[d] = trans[d] + step[3 + d]
        for j in range(15):
            for a in range(3):
                e_new[j, a] = euler[j, a] + step[6 + 3 * j + a]
        for c in range(NP):
            biggest = max(biggest, abs(step[c]))
        forward(R_new, t_new, e_new, parent, rel, A0, p0, off, tip_joint, tip_off, kp_src, Q, M, t, m21, kp)
        cost_new = _frame_cost(kp, R_new, t_new, e_new, y, w, pR, pt, pe, ws, wl, wp, lo, hi, tmp3, tmp33)
        ok = cost_new < cost
        gain = (cost - cost_new) / max(cost, 1e-30)
        if ok:
            R[:] = R_new
            trans[:] = t_new
            euler[:] = e_new
            cost = cost_new
            need_jac = True
            mu = max(mu * 0.3, 1e-9)
        else:
            mu = min(mu * 10.0, 1e9)
            # Restore the forward kinematics of the kept point.
            forward(R, trans, euler, parent, rel, A0, p0, off, tip_joint, tip_off, kp_src, Q, M, t, m21, kp)
        if biggest < tol or (ok and gain <= rtol) or cost <= 1e-16:
            break
    num = 0.0
    den = 0.0
    for i in range(21):
        kp_out[i, 0], kp_out[i, 1], kp_out[i, 2] = kp[i, 0], kp[i, 1], kp[i, 2]
        if w[i] > 0.0:
            dx, dy, dz = kp[i, 0] - y[i, 0], kp[i, 1] - y[i, 1], kp[i, 2] - y[i, 2]
            num += w[i] * math.sqrt(dx * dx + dy * dy + dz * dz)
            den += w[i]
    log_rot(R, pose_out[0])
    L = np.empty((3, 3))
    for k in range(1, 16):
        euler_xyz(euler[k - 1, 0], euler[k - 1, 1], euler[k - 1, 2], L)
        log_rot(L, pose_out[k])
    return cost, num / max(den, 1e-12), it
