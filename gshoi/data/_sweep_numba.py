"""Compiled kernels of :func:`gshoi.data.user_mesh.self_intersections`: box pairs, crossing tests.

Imported lazily (numba is heavy); compiled once and cached on disk like the hand's kernels.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_jit = nb.njit(cache=True, nogil=True)


@_jit
def _sweep(lo, hi, order, axis, out):  # pragma: no cover - compiled
    """Fill out [C, 2] with overlapping box pairs; returns the count, or -1 if out is too small.

    order: boxes sorted by lo[:, axis]; for each box, later boxes are scanned until one starts
    past its end on that axis, and kept when they overlap on the other two as well.
    """
    n = len(order)
    c = 0
    for ii in range(n):
        i = order[ii]
        end = hi[i, axis]
        for jj in range(ii + 1, n):
            j = order[jj]
            if lo[j, axis] > end:
                break
            ok = True
            for k in range(3):
                if lo[i, k] > hi[j, k] or lo[j, k] > hi[i, k]:
                    ok = False
            if ok:
                if c == len(out):
                    return -1
                out[c, 0] = min(i, j)
                out[c, 1] = max(i, j)
                c += 1
    return c


def box_pairs(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """[P, 2] pairs (i < j) of the boxes lo, hi [N, 3] that overlap (touching counts).

    Sweeps along the axis where boxes are thinnest relative to the spread, so a cup's
    tall wall slivers are swept across rather than along.
    """
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    spread = np.maximum(hi.max(0) - lo.min(0), 1e-300)
    axis = int(np.argmin((hi - lo).mean(0) / spread))
    order = np.argsort(lo[:, axis], kind="stable").astype(np.int64)
    cap = 12 * len(lo) + 1024  # a closed mesh: about 7 to 10 pairs a face (its one-ring)
    while True:
        out = np.empty((cap, 2), np.int64)
        c = _sweep(lo, hi, order, axis, out)
        if c >= 0:
            return out[:c]
        cap *= 2


@_jit
def _dot(u, v):  # pragma: no cover - compiled
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@_jit
def _cross(u, v):  # pragma: no cover - compiled
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


@_jit
def segment_crosses(p, q, a, b, c, tol, edge_tol):  # pragma: no cover - compiled
    """True if segment p→q passes through triangle abc (all [3]).

    Both ends must lie more than ``tol`` off the triangle's plane, on opposite sides (a
    touch is not a crossing); the crossing point may lie on the triangle's edges (within
    ``edge_tol``), so a segment through the shared edge of two faces is not missed by both.
    """
    n = _cross(b - a, c - a)
    area2 = np.sqrt(_dot(n, n))
    if area2 == 0.0:
        return False
    n = n / area2
    dp = _dot(p - a, n)
    dq = _dot(q - a, n)
    if not ((dp > tol and dq < -tol) or (dp < -tol and dq > tol)):
        return False
    x = p + (dp / (dp - dq)) * (q - p)
    for e0, e1 in ((a, b), (b, c), (c, a)):
        edge = e1 - e0
        length = np.sqrt(_dot(edge, edge))
        if length > 0.0 and _dot(_cross(edge, x - e0), n) / length < -edge_tol:
            return False
    return True


@_jit
def crossing(V, F, pairs, tol, edge_tol, hit):  # pragma: no cover - compiled
    """hit [P] = the faces of each pair [P, 2] pass through each other (see self_intersections)."""
    for k in range(len(pairs)):
        f, g = F[pairs[k, 0]], F[pairs[k, 1]]
        shared = 0
        cf = -1  # corner of f on the shared vertex
        cg = -1
        for i in range(3):
            for j in range(3):
                if f[i] == g[j]:
                    shared += 1
                    cf, cg = i, j
        out = False
        if shared == 0:
            for i in range(3):
                p, q = V[f[i]], V[f[(i + 1) % 3]]
                u, w = V[g[i]], V[g[(i + 1) % 3]]
                if segment_crosses(p, q, V[g[0]], V[g[1]], V[g[2]], tol, edge_tol) or segment_crosses(
                    u, w, V[f[0]], V[f[1]], V[f[2]], tol, edge_tol
                ):
                    out = True
                    break
        elif shared == 1:
            out = segment_crosses(
                V[f[(cf + 1) % 3]], V[f[(cf + 2) % 3]], V[g[0]], V[g[1]], V[g[2]], tol, edge_tol
            ) or segment_crosses(
                V[g[(cg + 1) % 3]], V[g[(cg + 2) % 3]], V[f[0]], V[f[1]], V[f[2]], tol, edge_tol
            )
        hit[k] = out
