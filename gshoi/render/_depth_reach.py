"""Reach tests and small helpers of the numba depth kernel (see :mod:`gshoi.render._depth_numba`).

Reach tests are conservative: they never drop a surfel that gives some pixel α ≥ 1/255.
* 2D term: projected centre within m = √(ρmax/2) px of the pixel-centre rectangle, centre z
  in [near, far];
* 3D term: a box test (a hit within r of the centre, on a pixel ray, z in [near, far]), then
  the exact lower bound of ρ3d over the rectangle of pixel rays: the ray → (u, v) map is a
  homography, so where n·d keeps its sign the rectangle maps to a convex quadrilateral in
  (u, v) and min ρ3d is the squared distance from the origin to it.
"""

from __future__ import annotations

import math

import numba as nb

_RUN = 16  # insertion-sort run length of the merge sort
_DN_MIN = 1e-6  # |n·d| / |d| at a rectangle corner below this: skip the homography bound

# Column layout of SurfelGrid.data.
_ISU, _ISV, _RHOC, _SU = 12, 13, 17, 18

_jit = nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
_jit_inline = nb.njit(cache=True, error_model="numpy", inline="always", fastmath={"contract"})


@_jit_inline
def _less(za: float, oa: int, zb: float, ob: int) -> bool:
    return za < zb or (za == zb and oa < ob)


@_jit
def _sort(z, o, p, n, z2, o2, p2):  # pragma: no cover - compiled
    """Sort the first n entries of (z, o, p) by (z, o): insertion-sorted runs, then bottom-up merges."""
    for s in range(0, n, _RUN):
        e = min(s + _RUN, n)
        for i in range(s + 1, e):
            zi, oi, pi = z[i], o[i], p[i]
            j = i - 1
            while j >= s and _less(zi, oi, z[j], o[j]):
                z[j + 1], o[j + 1], p[j + 1] = z[j], o[j], p[j]
                j -= 1
            z[j + 1], o[j + 1], p[j + 1] = zi, oi, pi
    width = _RUN
    sz, so, sp, dz, do, dp = z, o, p, z2, o2, p2
    swapped = False
    while width < n:
        for s in range(0, n, 2 * width):
            mid = min(s + width, n)
            e = min(s + 2 * width, n)
            a, b, k = s, mid, s
            while a < mid and b < e:
                if _less(sz[b], so[b], sz[a], so[a]):
                    dz[k], do[k], dp[k] = sz[b], so[b], sp[b]
                    b += 1
                else:
                    dz[k], do[k], dp[k] = sz[a], so[a], sp[a]
                    a += 1
                k += 1
            while a < mid:
                dz[k], do[k], dp[k] = sz[a], so[a], sp[a]
                a += 1
                k += 1
            while b < e:
                dz[k], do[k], dp[k] = sz[b], so[b], sp[b]
                b += 1
                k += 1
        sz, so, sp, dz, do, dp = dz, do, dp, sz, so, sp
        swapped = not swapped
        width *= 2
    if swapped:
        for i in range(n):
            z[i], o[i], p[i] = z2[i], o2[i], p2[i]


@_jit_inline
def _clampf(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else (hi if v > hi else v)


@_jit_inline
def _reach2d(x, y, z, m, near, far, fx, fy, cx, cy, qx0, qx1, qy0, qy1) -> bool:
    """Low-pass term: centre z in (near, far] and projection within m px of [qx0, qx1] × [qy0, qy1].

    Division- and branch-free: distances are compared after multiplying by z.
    """
    X = fx * x + cx * z
    Y = fy * y + cy * z
    dx = max(qx0 * z - X, 0.0, X - qx1 * z)
    dy = max(qy0 * z - Y, 0.0, Y - qy1 * z)
    return (z > near) & (z <= far) & (dx * dx + dy * dy <= m * m * z * z)


@_jit_inline
def _reach3d_box(x, y, z, r, near, far, sx0, sx1, sy0, sy1) -> bool:
    """3D term, coarse: a point within r of the centre on a ray of the slope rectangle, z in [near, far].

    Branch-free (the outcome is unpredictable, so mispredictions would dominate).
    """
    h0 = max(near, z - r)
    h1 = min(far, z + r)
    okx = (x >= min(sx0 * h0, sx0 * h1) - r) & (x <= max(sx1 * h0, sx1 * h1) + r)
    oky = (y >= min(sy0 * h0, sy0 * h1) - r) & (y <= max(sy1 * h0, sy1 * h1) + r)
    return (h0 <= h1) & okx & oky


@_jit_inline
def _frame(data, q, R, t, fr):
    """Camera-space frame of surfel q into fr[0:17]: c, t_u, t_v, n, c·n, c·t_u, c·t_v, 1/s_u, 1/s_v."""
    for r in range(3):
        fr[r] = R[r, 0] * data[q, 0] + R[r, 1] * data[q, 1] + R[r, 2] * data[q, 2] + t[r]
        for col in range(3):  # rotation column col → fr[3 + 3·col + r]
            fr[3 + 3 * col + r] = (
                R[r, 0] * data[q, 3 + col] + R[r, 1] * data[q, 6 + col] + R[r, 2] * data[q, 9 + col]
            )
    fr[12] = fr[0] * fr[9] + fr[1] * fr[10] + fr[2] * fr[11]
    fr[13] = fr[0] * fr[3] + fr[1] * fr[4] + fr[2] * fr[5]
    fr[14] = fr[0] * fr[6] + fr[1] * fr[7] + fr[2] * fr[8]
    fr[15] = data[q, _ISU]
    fr[16] = data[q, _ISV]


@_jit_inline
def _uv(fr, xs, ys, inv_dnorm):
    """(u, v, n·d / |d|) where the ray of slopes (xs, ys) (1/|d| = inv_dnorm) meets the plane of frame fr."""
    dn = xs * fr[9] + ys * fr[10] + fr[11]
    th = fr[12] / dn
    u = (th * (xs * fr[3] + ys * fr[4] + fr[5]) - fr[13]) * fr[15]
    v = (th * (xs * fr[6] + ys * fr[7] + fr[8]) - fr[14]) * fr[16]
    return u, v, dn * inv_dnorm


@_jit_inline
def _seg_d2(ax, ay, bx, by) -> float:
    """Squared distance from the origin to the segment a–b."""
    ex, ey = bx - ax, by - ay
    ee = ex * ex + ey * ey
    s = 0.0 if ee <= 0.0 else _clampf(-(ax * ex + ay * ey) / ee, 0.0, 1.0)
    px, py = ax + s * ex, ay + s * ey
    return px * px + py * py


@_jit_inline
def _quad_reach(u0, v0, d0, u1, v1, d1, u2, v2, d2, u3, v3, d3, rho) -> bool:
    """Can ρ3d = u² + v² ≤ rho somewhere inside the quadrilateral with these (u, v) corners?

    The corners are the images of a rectangle of ray slopes in order; d are n·d/|d| there. The
    ray → plane map is projective, so where n·d keeps one sign the image is this convex
    quadrilateral and min ρ3d is the squared distance from the origin to it.
    """
    if u0 * u0 + v0 * v0 <= rho or u1 * u1 + v1 * v1 <= rho or u2 * u2 + v2 * v2 <= rho:
        return True
    if u3 * u3 + v3 * v3 <= rho:
        return True
    if min(d0, d1, d2, d3) <= _DN_MIN and max(d0, d1, d2, d3) >= -_DN_MIN:
        return True  # the plane's horizon may cross the rectangle: no bound
    c0 = u0 * v1 - v0 * u1  # (b − a) × (0 − a) = a × b for each edge a → b
    c1 = u1 * v2 - v1 * u2
    c2 = u2 * v3 - v2 * u3
    c3 = u3 * v0 - v3 * u0
    if (c0 >= 0.0 and c1 >= 0.0 and c2 >= 0.0 and c3 >= 0.0) or (
        c0 <= 0.0 and c1 <= 0.0 and c2 <= 0.0 and c3 <= 0.0
    ):
        return True  # the surfel centre projects inside
    d = min(_seg_d2(u0, v0, u1, v1), _seg_d2(u1, v1, u2, v2))
    d = min(d, _seg_d2(u2, v2, u3, v3), _seg_d2(u3, v3, u0, v0))
    return d * (1.0 - 1e-9) <= rho


@_jit_inline
def _classify(cen, q, R, t, near, far, fx, fy, cx, cy, W, H, sl, a, b):
    """(camera z of surfel q's centre, code): 0 rejected, 1 reaches a pixel, 2 needs the exact bound.

    Rejected: centre z outside [a, b) or ≤ near, or out of reach of both terms by the cheap
    tests. Branch-free, since the outcomes are unpredictable.
    """
    px_, py_, pz_ = cen[q, 0], cen[q, 1], cen[q, 2]
    z = R[2, 0] * px_ + R[2, 1] * py_ + R[2, 2] * pz_ + t[2]
    x = R[0, 0] * px_ + R[0, 1] * py_ + R[0, 2] * pz_ + t[0]
    y = R[1, 0] * px_ + R[1, 1] * py_ + R[1, 2] * pz_ + t[1]
    inslab = (z >= a) & (z < b) & (z > near)
    ok2 = _reach2d(x, y, z, cen[q, 4], near, far, fx, fy, cx, cy, 0.5, W - 0.5, 0.5, H - 0.5)
    box = _reach3d_box(x, y, z, cen[q, 3], near, far, sl[0], sl[1], sl[2], sl[3])
    code = 1 if ok2 else (2 if box else 0)
    return z, (code if inslab else 0)


@_jit_inline
def _exact_reach(data, cen, q, R, t, fr, sl, cn) -> bool:
    """Exact 3D-term test of surfel q against the image's ray rectangle (homography bound)."""
    _frame(data, q, R, t, fr)
    u0, v0, d0 = _uv(fr, sl[0], sl[2], cn[0])
    u1, v1, d1 = _uv(fr, sl[1], sl[2], cn[1])
    u2, v2, d2 = _uv(fr, sl[1], sl[3], cn[2])
    u3, v3, d3 = _uv(fr, sl[0], sl[3], cn[3])
    return _quad_reach(u0, v0, d0, u1, v1, d1, u2, v2, d2, u3, v3, d3, cen[q, 5])


@_jit_inline
def _ellipse_box(data, q, R, t, near, far, sx0, sx1, sy0, sy1) -> bool:
    """3D term, tighter than :func:`_reach3d_box`: the camera-axis bounding box of the ellipse
    u² + v² ≤ ρmax (half-extent along e: √ρmax·|(e·s_u t_u, e·s_v t_v)|) against the slope
    rectangle, hit z in [near, far]. Conservative, branch-free; a cheap filter before the
    exact test."""
    rho = data[q, _RHOC]
    p0, p1, p2 = data[q, 0], data[q, 1], data[q, 2]
    x = R[0, 0] * p0 + R[0, 1] * p1 + R[0, 2] * p2 + t[0]
    y = R[1, 0] * p0 + R[1, 1] * p1 + R[1, 2] * p2 + t[1]
    z = R[2, 0] * p0 + R[2, 1] * p1 + R[2, 2] * p2 + t[2]
    h = [0.0, 0.0, 0.0]
    for k in range(3):
        a = R[k, 0] * data[q, _SU] + R[k, 1] * data[q, _SU + 1] + R[k, 2] * data[q, _SU + 2]
        b = R[k, 0] * data[q, _SU + 3] + R[k, 1] * data[q, _SU + 4] + R[k, 2] * data[q, _SU + 5]
        h[k] = math.sqrt(rho * (a * a + b * b)) * (1.0 + 1e-9) + 1e-12
    h0 = max(near, z - h[2])
    h1 = min(far, z + h[2])
    okx = (x >= min(sx0 * h0, sx0 * h1) - h[0]) & (x <= max(sx1 * h0, sx1 * h1) + h[0])
    oky = (y >= min(sy0 * h0, sy0 * h1) - h[1]) & (y <= max(sy1 * h0, sy1 * h1) + h[1])
    return (h0 <= h1) & okx & oky
