"""Numba kernels of the fast depth renderer (CPU). Import only through :mod:`gshoi.render.fast_depth`.

One parallel launch renders every camera. Per camera the kernel marches slabs of
camera-space centre depth front to back. For each slab it gathers, from the per-class uniform
grids of :class:`gshoi.render.culling.SurfelGrid`, the surfels whose centre z lies in the slab and that
can reach a pixel (exact bounds, see below), sorts them by (centre z, index), and composites
each over the 8×8 pixel tiles it can reach, with a branch-free pixel loop that LLVM
vectorises (one flat tile table with compile-time row offsets, indexed through a per-tile
view, so addresses are affine and rows provably disjoint; an int32 counter, so float32 runs
8 lanes wide). The camera stops once every pixel has stopped (T < 1e-4 or the depth-bound
rule of :mod:`gshoi.render.fast_depth`), so surfels behind an opaque front are never
gathered. Slabs partition centre depth, so the overall order is the reference order.

The reach tests (exact, conservative culling) live in :mod:`gshoi.render._depth_reach`.
Geometry is float64; compositing runs in the type of kc (float32 or float64). The only
fast-math flag is "contract" (fused multiply-add), and exp(−ρ/2) is a polynomial (relative
error < 3e-10) so that the pixel loop vectorises.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from gshoi.render._depth_reach import (
    _DN_MIN,
    _clampf,
    _classify,
    _ellipse_box,
    _exact_reach,
    _frame,
    _quad_reach,
    _reach2d,
    _sort,
    _uv,
)
from gshoi.render.culling import ALPHA_MAX, ALPHA_MIN, T_STOP

_PAR_EPS2 = 1e-16  # (|n·d| / |d|)² below this: the ray is parallel to the surfel plane
_RHO_CLAMP = 11.2  # > 2·ln 255: any larger ρ gives α < 1/255 for opacity ≤ 1, so ρ is clamped here
_TILE = 8  # pixel tiles are 8×8 (padded: pixels outside the image never composite)
_TP = _TILE * _TILE
_ROWS = 7  # per-pixel rows of the tile table: x, y, parallel threshold, T, Σw, Σwz, median
_TSTRIDE = _ROWS * _TP

# Column layout of SurfelGrid.data.
_OP, _R3, _M2, _RHO = 14, 15, 16, 17
_SQRT2 = math.sqrt(2.0)
_NFR = 18  # camera-space frame: c(3) u(3) v(3) n(3) pcn pcu pcv 1/su 1/sv, then r_max (per camera)

_jit = nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
_jit_inline = nb.njit(cache=True, error_model="numpy", inline="always", fastmath={"contract"})


@_jit_inline
def _tile_loop(tb, tl, kc, fc, check_par, check_z):
    """Composite one surfel (its constants in fc) over the 64 pixels of tile tl; returns pixels finished.

    tb: flat tile table, tile tl's rows (_ROWS of them, 64 pixels each) from tl·_TSTRIDE: ray slopes
    x, y, parallel threshold, then T, Σw, Σwz, median. Branch-free, with the compile-time row
    length, so that LLVM proves the rows disjoint and vectorises the loop. check_par / check_z
    = False drop the parallel-ray and near/far tests where the caller proved they cannot
    trigger (always passed as literals).
    """
    ZERO, ONE, HALF, INF = kc[0], kc[1], kc[2], kc[4]
    AMIN, AMAX, TSTOP, RCLAMP, NEG32 = kc[5], kc[6], kc[7], kc[8], kc[9]
    e9, e8, e7, e6, e5, e4, e3, e2 = kc[10], kc[11], kc[12], kc[13], kc[14], kc[15], kc[16], kc[17]
    zc, nzc, dn0, au, av = fc[0], fc[1], fc[2], fc[3], fc[4]
    u0, u1, v0, v1, n0, n1 = fc[5], fc[6], fc[7], fc[8], fc[9], fc[10]
    isu, isv, op, xc, yc, sfx, sfy = fc[11], fc[12], fc[13], fc[14], fc[15], fc[16], fc[17]
    nearf, farf, zlo, zhi, eps = fc[18], fc[19], fc[20], fc[21], kc[18]
    # A view of this tile, indexed by constants + k ≥ 0: no negative-index wraparound, affine addresses.
    tt = tb[tl * _TSTRIDE : (tl + 1) * _TSTRIDE]
    rx, ry, rp, rT, rW, rZ, rM = 0, _TP, 2 * _TP, 3 * _TP, 4 * _TP, 5 * _TP, 6 * _TP
    fin = np.int32(0)  # int32, not int64: an i64 counter beside float32 lanes stops vectorisation
    for k in range(_TP):
        dx = tt[rx + k] - xc
        dy = tt[ry + k] - yc
        dnd = dx * n0 + dy * n1
        dn = dn0 + dnd  # n·d of this pixel's ray
        par = (dn * dn < tt[rp + k]) if check_par else False
        inv = ONE / (ONE if par else dn)
        td = nzc * dnd * inv  # hit z − centre z
        th = zc + td  # hit z
        uu = (td * au + th * (dx * u0 + dy * u1)) * isu
        vv = (td * av + th * (dx * v0 + dy * v1)) * isv
        r3 = INF if par else uu * uu + vv * vv
        ex = dx * sfx
        ey = dy * sfy
        r2 = ex * ex + ey * ey  # 2·|pixel − projected centre|²
        use3 = r3 <= r2
        rho = min(r3 if use3 else r2, RCLAMP)
        zi = th if use3 else zc
        y = rho * NEG32  # exp(−ρ/2) = exp(y)^16, Taylor degree 9 in y ∈ [−0.35, 0]
        p = e9 * y + e8
        p = p * y + e7
        p = p * y + e6
        p = p * y + e5
        p = p * y + e4
        p = p * y + e3
        p = p * y + e2
        p = p * y + ONE
        p = p * y + ONE
        p = p * p
        p = p * p
        p = p * p
        p = p * p
        a = min(op * p, AMAX)
        # Stop rule (fast_depth docstring): before and after this surfel, a pixel stops once
        # T < T_STOP, or T < ½ and T·max(zhi − D, D − zlo) < ε (D = Σwz/Σw, multiplied out).
        Tp = tt[rT + k]  # < 0 once stopped (|T| kept), 0 on padding pixels
        sw0 = tt[rW + k]
        swz0 = tt[rZ + k]
        dz0 = max(zhi * sw0 - swz0, swz0 - zlo * sw0)
        stop0 = (Tp < TSTOP) | ((Tp < HALF) & (Tp * dz0 < eps * sw0))
        started = Tp > ZERO
        live = started & (not stop0)
        ok = (a >= AMIN) & live
        if check_z:
            ok = ok & (zi >= nearf) & (zi <= farf)
        a = a if ok else ZERO
        w = a * Tp  # 0 where not composited (zi is finite)
        sw = sw0 + w
        swz = swz0 + w * zi
        tt[rW + k] = sw
        tt[rZ + k] = swz
        Tn = Tp * (ONE - a)
        mo = tt[rM + k]  # load first: a conditional load would stop vectorisation
        tt[rM + k] = zi if ((Tn < HALF) & (Tp >= HALF)) else mo  # crossing ⇒ composited
        dz1 = max(zhi * sw - swz, swz - zlo * sw)
        stop1 = (Tn < TSTOP) | ((Tn < HALF) & (Tn * dz1 < eps * sw))
        newly = started & (stop0 | stop1)  # later surfels have zlo ≥ this one's: they stop too
        tt[rT + k] = -Tn if newly else Tn
        fin = np.int32(fin + (np.int32(1) if newly else np.int32(0)))
    return fin


@_jit
def _composite(data, pos, R, t, fx, fy, cx, cy, near, far, W, H, TW, TH, ntx, nty, tb, tile_act,
               gx, gy, gn, guv, kc, fc, cull, fr, st):  # fmt: skip
    """Composite surfel ``pos`` over the tiles it can reach; returns the number of pixels it finished.

    tb: [ntiles·_TSTRIDE] tile table (see :func:`_tile_loop`; padding pixels have T = 0 and never
    composite). tb, kc, fc
    share the compositing float type (float32 or float64); kc holds its constants.
    gx [ntx+1], gy [nty+1], gn: tile-edge ray slopes and |d| there; guv: scratch for (u, v, n·d/|d|).
    """
    _frame(data, pos, R, t, fr)
    c0, c1, c2 = fr[0], fr[1], fr[2]
    ic2 = 1.0 / c2
    pmx = fx * c0 * ic2 + cx
    pmy = fy * c1 * ic2 + cy
    ntiles = tile_act.shape[0]
    if cull:
        r = data[pos, _R3]
        m = data[pos, _M2]
        # 2D footprint: centres of pixels within m px of the projected centre
        bx0, bx1 = pmx - m, pmx + m
        by0, by1 = pmy - m, pmy + m
        zlo = max(c2 - r, near)
        zhi = min(c2 + r, far)
        if zlo <= zhi and zlo <= 0.0:  # near = 0: hits can be arbitrarily close, take the image
            bx0, bx1, by0, by1 = -np.inf, np.inf, -np.inf, np.inf
        elif zlo <= zhi:  # 3D footprint: projection of the ball of radius r with z in [zlo, zhi]
            il, ih = (1.0 + 1e-12) / zlo, (1.0 - 1e-12) / zhi  # widened against rounding
            a0, a1 = (c0 - r) * il, (c0 - r) * ih
            b0, b1 = (c0 + r) * il, (c0 + r) * ih
            bx0 = min(bx0, fx * min(a0, a1) + cx)
            bx1 = max(bx1, fx * max(b0, b1) + cx)
            a0, a1 = (c1 - r) * il, (c1 - r) * ih
            b0, b1 = (c1 + r) * il, (c1 + r) * ih
            by0 = min(by0, fy * min(a0, a1) + cy)
            by1 = max(by1, fy * max(b0, b1) + cy)
        # pixel centre i + 0.5 in [bx0, bx1]; widened by 1e-6 px against rounding
        i0 = max(math.ceil(_clampf(bx0 - 0.5 - 1e-6, -1.0, W + 1.0)), 0)
        i1 = min(math.floor(_clampf(bx1 - 0.5 + 1e-6, -1.0, W + 1.0)), W - 1)
        j0 = max(math.ceil(_clampf(by0 - 0.5 - 1e-6, -1.0, H + 1.0)), 0)
        j1 = min(math.floor(_clampf(by1 - 0.5 + 1e-6, -1.0, H + 1.0)), H - 1)
        if i0 > i1 or j0 > j1:
            return 0
    else:
        i0, i1, j0, j1 = 0, W - 1, 0, H - 1
    ti0, ti1, tj0, tj1 = i0 // TW, i1 // TW, j0 // TH, j1 // TH
    test_tiles = cull and ntiles > 1
    if test_tiles:  # (u, v) at the tile-edge grid points the footprint touches
        for gj in range(tj0, tj1 + 2):
            for gi in range(ti0, ti1 + 2):
                g = gj * (ntx + 1) + gi
                guv[g, 0], guv[g, 1], guv[g, 2] = _uv(fr, gx[gi], gy[gj], gn[g])

    # Per-surfel constants in the compositing float type (stored through fc to cast them).
    fc[0], fc[1], fc[2] = c2, -c2, fr[12] * ic2  # centre z, −z, n·d at the centre ray
    fc[3], fc[4] = fr[13] * ic2, fr[14] * ic2  # (d_c · t_u), (d_c · t_v)
    fc[5], fc[6], fc[7], fc[8], fc[9], fc[10] = fr[3], fr[4], fr[6], fr[7], fr[9], fr[10]
    fc[11], fc[12], fc[13] = fr[15], fr[16], data[pos, _OP]
    fc[14], fc[15] = c0 * ic2, c1 * ic2  # centre ray slopes
    fc[16], fc[17] = fx * _SQRT2, fy * _SQRT2
    fc[18], fc[19] = near, far
    fc[20] = max(near, c2 - fr[17])  # no later surfel contributes a z below this (fr[17] = r_max)
    r = data[pos, _R3]
    zin = (c2 - r > near) & (c2 + r < far)  # every contributing z lies in [near, far]

    finished = 0
    for tj in range(tj0, tj1 + 1):
        for ti in range(ti0, ti1 + 1):
            tl = tj * ntx + ti
            if tile_act[tl] <= 0:
                continue
            if test_tiles:  # exact reach test on this tile (the gather tested the whole image)
                qx0 = ti * TW + 0.5
                qx1 = min(W, ti * TW + TW) - 0.5
                qy0 = tj * TH + 0.5
                qy1 = min(H, tj * TH + TH) - 0.5
                if not _reach2d(c0, c1, c2, data[pos, _M2], near, far, fx, fy, cx, cy, qx0, qx1, qy0, qy1):
                    g00 = tj * (ntx + 1) + ti
                    g01 = g00 + ntx + 1
                    g10, g11 = g00 + 1, g01 + 1
                    if not _quad_reach(
                        guv[g00, 0], guv[g00, 1], guv[g00, 2], guv[g10, 0], guv[g10, 1], guv[g10, 2],
                        guv[g11, 0], guv[g11, 1], guv[g11, 2], guv[g01, 0], guv[g01, 1], guv[g01, 2],
                        data[pos, _RHO],
                    ):  # fmt: skip
                        continue
            # parallel rays are impossible where n·d keeps one sign, away from 0, over the tile
            if test_tiles:
                g00 = tj * (ntx + 1) + ti
                g01 = g00 + ntx + 1
                d0, d1, d2, d3 = guv[g00, 2], guv[g00 + 1, 2], guv[g01 + 1, 2], guv[g01, 2]
                nopar = min(d0, d1, d2, d3) > _DN_MIN or max(d0, d1, d2, d3) < -_DN_MIN
            else:  # the image corners' n·d / |d|, without the divisions of _uv
                i2, i3 = nty * (ntx + 1) + ntx, nty * (ntx + 1)
                e0 = gx[0] * fr[9] + gy[0] * fr[10] + fr[11]
                e1 = gx[ntx] * fr[9] + gy[0] * fr[10] + fr[11]
                e2 = gx[ntx] * fr[9] + gy[nty] * fr[10] + fr[11]
                e3 = gx[0] * fr[9] + gy[nty] * fr[10] + fr[11]
                e0, e1, e2, e3 = e0 * gn[0], e1 * gn[ntx], e2 * gn[i2], e3 * gn[i3]  # n·d / |d|
                nopar = min(e0, e1, e2, e3) > _DN_MIN or max(e0, e1, e2, e3) < -_DN_MIN
            nopar = nopar and kc[23] > 0.5
            if nopar and zin:
                fin = _tile_loop(tb, tl, kc, fc, False, False)
            else:
                fin = _tile_loop(tb, tl, kc, fc, True, True)
            st[3] += _TP
            tile_act[tl] -= fin
            finished += fin
    return finished


@_jit
def _setup_pixels(fx, fy, cx, cy, W, H, TW, TH, tb, tile_act, gx, gy, gn):
    """Fill the tile-major per-pixel ray table and tile-edge grid, and reset the compositing state."""
    ntx = (W + TW - 1) // TW
    nty = (H + TH - 1) // TH
    for tj in range(nty):
        for ti in range(ntx):
            tl = tj * ntx + ti
            nact = 0
            for lj in range(TH):
                for li in range(TW):
                    k = lj * TW + li
                    i = ti * TW + li
                    j = tj * TH + lj
                    xr = (i + 0.5 - cx) / fx
                    yr = (j + 0.5 - cy) / fy
                    b = tl * _TSTRIDE + k
                    tb[b] = xr
                    tb[b + _TP] = yr
                    tb[b + 2 * _TP] = _PAR_EPS2 * (xr * xr + yr * yr + 1.0)
                    inside = i < W and j < H
                    tb[b + 3 * _TP] = 1.0 if inside else 0.0  # padding pixels never composite
                    tb[b + 4 * _TP] = 0.0
                    tb[b + 5 * _TP] = 0.0
                    tb[b + 6 * _TP] = 0.0
                    nact += 1 if inside else 0
            tile_act[tl] = nact
    for gi in range(ntx + 1):  # tile edges (pixel-edge lines, clamped to the image)
        gx[gi] = (min(gi * TW, W) - cx) / fx
    for gj in range(nty + 1):
        gy[gj] = (min(gj * TH, H) - cy) / fy
    for gj in range(nty + 1):
        for gi in range(ntx + 1):
            gn[gj * (ntx + 1) + gi] = 1.0 / math.sqrt(gx[gi] * gx[gi] + gy[gj] * gy[gj] + 1.0)


@_jit
def _render_camera(
    data, cen, orig, cell_start, cls_f, cls_i, r_typ, r_max, m_max, sph_c, sph_r,
    V, K, near, far, W, H, cull, TW, TH, tb, tile_act, gx, gy, gn, guv, kc, fc,
    bz, bo, bp, bz2, bo2, bp2, fr, st, stage, slab_limit,
):  # fmt: skip
    """Render one camera into the tile table tb; returns the number of surfels composited.

    st (stats, int64): slabs, candidates, composited, pixel evaluations, doubtful, cells scanned,
    surfels tested. stage 1 / 2 stop after gathering / sorting (profiling); slab_limit ≥ 0 caps
    the number of slabs.
    """
    R = V[:3, :3]
    t = V[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    ntx = (W + TW - 1) // TW
    nty = (H + TH - 1) // TH
    _setup_pixels(fx, fy, cx, cy, W, H, TW, TH, tb, tile_act, gx, gy, gn)
    M = data.shape[0]
    if M == 0:
        return 0
    active = W * H
    ncomp = 0
    # Depth bounds of the stop rule: every contributing z lies in [near, far] and within r_max
    # of a centre, and every centre lies in the bounding sphere.
    zc = R[2, 0] * sph_c[0] + R[2, 1] * sph_c[1] + R[2, 2] * sph_c[2] + t[2]
    fr[17] = r_max
    fc[21] = min(far, zc + sph_r + r_max)
    if not cull:  # one slab holding every surfel in front of the near plane, full image
        n = 0
        for q in range(M):
            z = R[2, 0] * cen[q, 0] + R[2, 1] * cen[q, 1] + R[2, 2] * cen[q, 2] + t[2]
            if z > near:
                bz[n], bo[n], bp[n] = z, orig[q], q
                n += 1
        _sort(bz, bo, bp, n, bz2, bo2, bp2)
        for k in range(n):
            active -= _composite(
                data, bp[k], R, t, fx, fy, cx, cy, near, far, W, H, TW, TH, ntx, nty, tb, tile_act,
                gx, gy, gn, guv, kc, fc, False, fr, st,
            )  # fmt: skip
            ncomp += 1
            if active <= 0:
                break
        return ncomp

    sl = np.empty(4)  # ray slopes of the outermost pixel centres
    sl[0], sl[1] = (0.5 - cx) / fx, (W - 0.5 - cx) / fx
    sl[2], sl[3] = (0.5 - cy) / fy, (H - 0.5 - cy) / fy
    cn = np.empty(4)  # |d| at the corners (x0, y0), (x1, y0), (x1, y1), (x0, y1)
    cn[0] = 1.0 / math.sqrt(sl[0] * sl[0] + sl[2] * sl[2] + 1.0)
    cn[1] = 1.0 / math.sqrt(sl[1] * sl[1] + sl[2] * sl[2] + 1.0)
    cn[2] = 1.0 / math.sqrt(sl[1] * sl[1] + sl[3] * sl[3] + 1.0)
    cn[3] = 1.0 / math.sqrt(sl[0] * sl[0] + sl[3] * sl[3] + 1.0)
    mx_, my_ = m_max / fx, m_max / fy  # 2D margin as a slope
    e0, e1, e2, e3 = sl[0] - mx_, sl[1] + mx_, sl[2] - my_, sl[3] + my_
    a = max(near, zc - sph_r)
    z_end = min(far + r_max, zc + sph_r)
    width = max(sl[1] - sl[0], sl[3] - sl[2]) + 2.0 * max(mx_, my_)
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    while a <= z_end and active > 0 and (slab_limit < 0 or st[0] < slab_limit):
        # Slab of centre depths [a, b): about as deep as a typical query box is wide.
        b = a + 2.0 * r_typ + width * (a + 2.0 * r_typ)
        if b <= a:  # step lost in rounding (absurd depths): force progress
            b = a + abs(a) * 1e-9 + 1e-12
        n = 0
        nq = 0
        for ck in range(cls_f.shape[0]):
            r_cut = cls_f[ck, 4]
            h = cls_f[ck, 3]
            hc = 0.8660254037844387 * h  # half diagonal of a cell
            nx, ny, coff = cls_i[ck, 0], cls_i[ck, 1], cls_i[ck, 3]
            # Camera-space box holding every centre of this class that can contribute from the slab.
            X0, X1, Y0, Y1 = np.inf, -np.inf, np.inf, -np.inf
            h0 = max(near, a - r_cut)
            h1 = min(far, b + r_cut)
            if h0 <= h1:
                X0 = min(sl[0] * h0, sl[0] * h1) - r_cut
                X1 = max(sl[1] * h0, sl[1] * h1) + r_cut
                Y0 = min(sl[2] * h0, sl[2] * h1) - r_cut
                Y1 = max(sl[3] * h0, sl[3] * h1) + r_cut
            g0 = max(a, near)
            g1 = min(b, far)
            if g0 <= g1:
                X0 = min(X0, min(e0 * g0, e0 * g1))
                X1 = max(X1, max(e1 * g0, e1 * g1))
                Y0 = min(Y0, min(e2 * g0, e2 * g1))
                Y1 = max(Y1, max(e3 * g0, e3 * g1))
            if X0 > X1:
                continue
            bc0, bc1, bc2 = 0.5 * (X0 + X1), 0.5 * (Y0 + Y1), 0.5 * (a + b)
            hb0, hb1, hb2 = 0.5 * (X1 - X0), 0.5 * (Y1 - Y0), 0.5 * (b - a)
            d0, d1, d2 = bc0 - t[0], bc1 - t[1], bc2 - t[2]
            empty = False
            for k in range(3):  # world AABB of the box → cell index ranges
                dk = cls_i[ck, k]
                wc = R[0, k] * d0 + R[1, k] * d1 + R[2, k] * d2
                wh = abs(R[0, k]) * hb0 + abs(R[1, k]) * hb1 + abs(R[2, k]) * hb2
                f0 = (wc - wh - cls_f[ck, k]) / h
                f1 = (wc + wh - cls_f[ck, k]) / h
                if f1 < 0.0 or f0 >= dk:
                    empty = True
                lo[k] = max(math.floor(max(f0, -1.0)), 0)
                hi[k] = min(math.floor(min(f1, dk + 1.0)), dk - 1)
            if empty:
                continue
            ox, oy, oz = cls_f[ck, 0], cls_f[ck, 1], cls_f[ck, 2]
            for iz in range(lo[2], hi[2] + 1):
                wz = oz + (iz + 0.5) * h
                for iy in range(lo[1], hi[1] + 1):
                    wy = oy + (iy + 0.5) * h
                    base = coff + nx * (iy + ny * iz)
                    for ix in range(lo[0], hi[0] + 1):
                        cid = ix + base
                        s0, s1 = cell_start[cid], cell_start[cid + 1]
                        if s0 == s1:
                            continue
                        # skip cells whose bounding ball misses the box
                        wx = ox + (ix + 0.5) * h
                        qz = R[2, 0] * wx + R[2, 1] * wy + R[2, 2] * wz + t[2]
                        if qz < a - hc or qz > b + hc:
                            continue
                        qx = R[0, 0] * wx + R[0, 1] * wy + R[0, 2] * wz + t[0]
                        if qx < X0 - hc or qx > X1 + hc:
                            continue
                        qy = R[1, 0] * wx + R[1, 1] * wy + R[1, 2] * wz + t[1]
                        if qy < Y0 - hc or qy > Y1 + hc:
                            continue
                        st[5] += 1
                        st[6] += s1 - s0
                        for q in range(s0, s1):  # branch-free appends to two lists
                            z, code = _classify(cen, q, R, t, near, far, fx, fy, cx, cy, W, H, sl, a, b)
                            bz[n], bo[n], bp[n] = z, orig[q], q
                            n += 1 if code == 1 else 0
                            bz2[nq], bp2[nq] = z, q
                            nq += 1 if code == 2 else 0
        st[4] += nq
        for k in range(nq):  # the exact test for the doubtful ones
            q = bp2[k]
            if _ellipse_box(data, q, R, t, near, far, sl[0], sl[1], sl[2], sl[3]) and _exact_reach(
                data, cen, q, R, t, fr, sl, cn
            ):
                bz[n], bo[n], bp[n] = bz2[k], orig[q], q
                n += 1
        st[0] += 1
        st[1] += n
        if n > 0 and stage != 1:
            _sort(bz, bo, bp, n, bz2, bo2, bp2)
        if n > 0 and stage == 0:
            for k in range(n):
                active -= _composite(
                    data, bp[k], R, t, fx, fy, cx, cy, near, far, W, H, TW, TH, ntx, nty, tb, tile_act,
                    gx, gy, gn, guv, kc, fc, True, fr, st,
                )  # fmt: skip
                ncomp += 1
                if active <= 0:
                    break
        a = b
    return ncomp


@nb.njit(cache=True, parallel=True, error_model="numpy", fastmath={"contract"})
def render_all(
    data, cen, orig, cell_start, cls_f, cls_i, r_typ, r_max, m_max, sph_c, sph_r,
    viewmats, Ks, near, far, W, H, cull, n_chunks, kc, out_depth, out_median, out_alpha, out_stats,
    stage, slab_limits,
):  # fmt: skip
    """Render every camera (prange over chunks of cameras).

    kc: compositing constants in the compositing float type (see :func:`constants`); outputs
    [C, H·W] of that type; stats [C, 7] int64.
    """
    C = viewmats.shape[0]
    M = data.shape[0]
    per = (C + n_chunks - 1) // n_chunks
    for ch in nb.prange(n_chunks):
        c_lo = ch * per
        c_hi = min(C, c_lo + per)
        if c_lo >= c_hi:
            continue
        TW, TH = _TILE, _TILE
        ntx = (W + TW - 1) // TW
        nty = (H + TH - 1) // TH
        nt = ntx * nty
        tb = np.empty(nt * _TSTRIDE, dtype=kc.dtype)
        tile_act = np.empty(nt, dtype=np.int64)
        gx = np.empty(ntx + 1)
        gy = np.empty(nty + 1)
        gn = np.empty((ntx + 1) * (nty + 1))
        guv = np.empty(((ntx + 1) * (nty + 1), 3))
        fc = np.empty(24, dtype=kc.dtype)
        fr = np.empty(_NFR)
        cap = max(M, 1)
        bz = np.empty(cap)
        bo = np.empty(cap, dtype=np.int64)
        bp = np.empty(cap, dtype=np.int64)
        bz2 = np.empty(cap)
        bo2 = np.empty(cap, dtype=np.int64)
        bp2 = np.empty(cap, dtype=np.int64)
        for c in range(c_lo, c_hi):
            st = out_stats[c]
            st[2] = _render_camera(
                data, cen, orig, cell_start, cls_f, cls_i, r_typ, r_max, m_max, sph_c, sph_r,
                viewmats[c], Ks[c], near[c], far[c], W, H, cull, TW, TH, tb, tile_act,
                gx, gy, gn, guv, kc, fc, bz, bo, bp, bz2, bo2, bp2, fr, st, stage, slab_limits[c],
            )  # fmt: skip
            for j in range(H):
                for i in range(W):
                    tl = (j // TH) * ntx + i // TW
                    k = (j % TH) * TW + i % TW
                    b = tl * _TSTRIDE + k
                    s = tb[b + 4 * _TP]
                    out_depth[c, j * W + i] = tb[b + 5 * _TP] / s if s > 0.0 else 0.0
                    out_median[c, j * W + i] = tb[b + 6 * _TP]
                    out_alpha[c, j * W + i] = 1.0 - abs(tb[b + 3 * _TP])


def constants(
    dtype, max_ray_norm: float = 1.0, max_opacity: float = 1.0, depth_tol: float = 0.0
) -> np.ndarray:
    """Compositing constants in ``dtype`` (float32 or float64), the kc argument of :func:`render_all`.

    max_ray_norm: the largest |d| (camera z = 1) of any pixel ray. The parallel-ray test is
    skipped on tiles where |n·d|/|d| > 1e-6 at the corners, which proves |n·d| ≥ 1e-8·|d| inside
    only while |d| varies by less than 100× over the image (any field of view below ~178°).
    max_opacity: the largest opacity; ρ is clamped where α < 1/255 is certain (2·ln(255·o) + 0.1).
    depth_tol: ε of the stop rule (metres); ≤ 0 keeps only T < 1e-4 (kc[18] = −1 never fires).
    """
    kc = np.zeros(24, dtype=dtype)
    kc[23] = 1.0 if max_ray_norm < 100.0 else 0.0
    clamp = max(_RHO_CLAMP, 2.0 * math.log(255.0 * max(max_opacity, 1e-30)) + 0.1)
    kc[:10] = [0.0, 1.0, 0.5, 2.0, np.inf, ALPHA_MIN, ALPHA_MAX, T_STOP, clamp, -1.0 / 32.0]
    kc[10:18] = [1.0 / math.factorial(k) for k in range(9, 1, -1)]  # Taylor coefficients 1/9! … 1/2!
    kc[18] = depth_tol if depth_tol > 0.0 else -1.0
    return kc
