"""Exact (conservative) culling bounds for 2D Gaussian surfels, and a uniform-grid spatial index.

Why: the fast depth renderer only composites the few surfels that can reach a tiny camera's
pixels. Culling must never drop a surfel that could contribute α ≥ 1/255 to a pixel, so every
bound here follows from the rasterisation semantics (see :mod:`gshoi.render.fast_depth`):

* α = min(0.99, o·exp(−ρ/2)) ≥ 1/255  ⇔  ρ ≤ ρmax = 2·ln(255·o)  (never if o < 1/255).
* 3D term: ρ3d = u² + v² ≤ ρmax puts the ray–plane hit within r = √ρmax·max(s_u, s_v) of the
  centre, and the hit's camera z must lie in [near, far].
* 2D (low-pass) term: ρ2d = 2·|pixel − projected centre|² ≤ ρmax puts the projected centre
  within m = √(ρmax/2) pixels (≤ 2.36 px) of a pixel centre, with the centre's z in [near, far].

The bounds carry a small relative safety margin so float rounding never culls a contributor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "ALPHA_MAX",
    "ALPHA_MIN",
    "DEPTH_TOL",
    "T_STOP",
    "SurfelGrid",
    "bounding_sphere",
    "build_grid",
    "frustum_slopes",
    "surfel_bounds",
    "surfel_bounds_np",
]

ALPHA_MIN = 1.0 / 255.0  # surfels with α below this are skipped
ALPHA_MAX = 0.99  # α is clamped to this
T_STOP = 1e-4  # a pixel stops once its transmittance drops below this
#: ε (metres) of the fast renderer's early stop: a pixel also stops once no later surfel can
#: move its expected depth by more than this (see gshoi.render.fast_depth). Half the 0.1 mm
#: agreement budget, so rounding and the reference's own T < 1e-4 cut keep the rest.
DEPTH_TOL = 5e-5
_REL_SAFETY = 1e-6  # relative widening of ρmax against rounding in either renderer
_ABS_SAFETY = 1e-6
_MAX_CELLS = 1 << 21  # upper bound on the number of grid cells


def surfel_bounds_np(scales: np.ndarray, opacities: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-surfel culling bounds. scales: [N, 2], opacities: [N] → (ρmax [N], r3d [N] m, m2d [N] px).

    ρmax is widened by a relative 1e-6 for safety. Surfels that can never reach α ≥ 1/255 get
    ρmax = r3d = m2d = −1.
    """
    o = np.asarray(opacities, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = 2.0 * np.log(np.maximum(255.0 * o, 1e-300))
    ok = rho >= 0.0
    rho = np.where(ok, rho * (1.0 + _REL_SAFETY) + _ABS_SAFETY, 0.0)
    smax = np.max(np.asarray(scales, dtype=np.float64), axis=-1) if len(o) else np.zeros(0)
    r3d = np.where(ok, np.sqrt(rho) * smax * (1.0 + _REL_SAFETY), -1.0)
    m2d = np.where(ok, np.sqrt(0.5 * rho) * (1.0 + _REL_SAFETY), -1.0)
    return np.where(ok, rho, -1.0), r3d, m2d


def surfel_bounds(scales: Tensor, opacities: Tensor) -> tuple[Tensor, Tensor]:
    """Torch version of :func:`surfel_bounds_np` without ρmax: scales [N, 2], opacities [N] → (r3d, m2d)."""
    rho = 2.0 * torch.log((255.0 * opacities).clamp_min(1e-30))
    ok = rho >= 0.0
    rho = torch.where(ok, rho * (1.0 + _REL_SAFETY) + _ABS_SAFETY, torch.zeros_like(rho))
    smax = scales.amax(dim=-1) if scales.shape[0] else scales.new_zeros(0)
    minus = torch.full_like(rho, -1.0)
    r3d = torch.where(ok, rho.sqrt() * smax * (1.0 + _REL_SAFETY), minus)
    m2d = torch.where(ok, (0.5 * rho).sqrt() * (1.0 + _REL_SAFETY), minus)
    return r3d, m2d


@dataclass
class SurfelGrid:
    """Surfels packed for the numba kernel: one uniform grid per class of culling radius.

    Surfels are split into classes of r3d within a factor of two of each other; each class has
    its own grid, with cells about as large as its radius, so a few big surfels neither inflate
    the query boxes of the small ones nor crowd their cells.

    ``data`` rows hold: mean (3), rotation matrix row-major (9; columns t_u, t_v, n), 1/s_u, 1/s_v,
    opacity, r3d, m2d, ρmax, s_u·t_u (3), s_v·t_v (3); ``centres`` packs what the gather loop
    reads into one 64-byte row per surfel (x, y, z, r3d, m2d, ρmax, opacity, 0), streamed through the cache.
    Rows are grouped by class, then by cell. ``cell_start`` is a CSR index (global row numbers)
    over all classes' cells; class k's cell (ix, iy, iz) is entry
    ``cls_i[k, 3] + ix + nx·(iy + ny·iz)``.
    """

    data: np.ndarray  # [M, 24] float64
    centres: np.ndarray  # [M, 8] float64
    orig: np.ndarray  # [M] int64 index into the caller's surfel arrays (for tie-breaking)
    cell_start: np.ndarray  # [total cells + 1] int64
    cls_f: np.ndarray  # [K, 5] float64 per class: grid origin (3), cell edge, max r3d
    cls_i: np.ndarray  # [K, 4] int64 per class: nx, ny, nz, offset of its first cell
    r_typ: float  # max r3d of the most populated class (sets the depth-slab thickness)
    r_max: float  # max r3d over all surfels
    m_max: float  # max m2d over all surfels (pixels)
    sphere_c: np.ndarray  # [3] bounding sphere of all centres
    sphere_r: float


def bounding_sphere(mu: np.ndarray) -> tuple[np.ndarray, float]:
    """Sphere holding every point of mu [M, 3] (M ≥ 1): centre of the bounding box, widened radius."""
    lo, hi = mu.min(axis=0), mu.max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = float(np.sqrt(((mu - centre) ** 2).sum(axis=1)).max())
    return centre, radius * (1.0 + 1e-9) + 1e-12


def _quat_to_matrix_np(q: np.ndarray) -> np.ndarray:
    """q: [N, 4] (w, x, y, z), normalised here → [N, 3, 3]."""
    q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-300)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(-1, 3, 3)  # fmt: skip


def build_grid(
    means: np.ndarray,  # [N, 3]
    quats: np.ndarray,  # [N, 4]
    scales: np.ndarray,  # [N, 2]
    opacities: np.ndarray,  # [N]
    *,
    cell_factor: float = 1.0,
    max_classes: int = 6,
) -> SurfelGrid:
    """Index the surfels that can ever be visible (α ≥ 1/255 somewhere) for the numba kernel.

    Classes: r3d in [r_min·2^k, r_min·2^(k+1)), the last class taking the rest. Each class's
    cell edge is ``cell_factor`` × its largest r3d (grown if a grid would exceed 2²¹ cells).
    """
    means = np.asarray(means, dtype=np.float64)
    rho, r3d, m2d = surfel_bounds_np(scales, opacities)
    keep = np.flatnonzero(r3d >= 0.0)
    n = len(keep)
    if n == 0:
        return SurfelGrid(
            data=np.zeros((0, 24)),
            centres=np.zeros((0, 8)),
            orig=np.zeros(0, dtype=np.int64),
            cell_start=np.zeros(1, dtype=np.int64),
            cls_f=np.zeros((0, 5)),
            cls_i=np.zeros((0, 4), dtype=np.int64),
            r_typ=0.0,
            r_max=0.0,
            m_max=0.0,
            sphere_c=np.zeros(3),
            sphere_r=0.0,
        )
    mu = means[keep]
    rot = _quat_to_matrix_np(np.asarray(quats, dtype=np.float64)[keep]).reshape(n, 9)
    sc = np.asarray(scales, dtype=np.float64)[keep]
    op = np.asarray(opacities, dtype=np.float64)[keep]
    r, m, rh = r3d[keep], m2d[keep], rho[keep]
    r_min = max(float(r.min()), 1e-12)
    cls = np.clip(np.floor(np.log2(np.maximum(r, r_min) / r_min)).astype(np.int64), 0, max_classes - 1)
    used = np.unique(cls)
    cls = np.searchsorted(used, cls)  # renumber the non-empty classes 0..K−1
    K = len(used)

    cls_f = np.zeros((K, 5))
    cls_i = np.zeros((K, 4), dtype=np.int64)
    key = np.zeros(n, dtype=np.int64)  # global cell id of each surfel
    offset = 0
    for k in range(K):
        sel = cls == k
        pts = mu[sel]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        rk = float(r[sel].max())
        h = max(cell_factor * rk, float(np.max(hi - lo)) / 1e6, 1e-9)
        dims = np.floor((hi - lo) / h).astype(np.int64) + 1
        while int(np.prod(dims)) > _MAX_CELLS:
            h *= 1.25
            dims = np.floor((hi - lo) / h).astype(np.int64) + 1
        ijk = np.clip(np.floor((pts - lo) / h).astype(np.int64), 0, dims - 1)
        key[sel] = offset + ijk[:, 0] + dims[0] * (ijk[:, 1] + dims[1] * ijk[:, 2])
        cls_f[k] = [lo[0], lo[1], lo[2], h, rk]
        cls_i[k] = [dims[0], dims[1], dims[2], offset]
        offset += int(np.prod(dims))
    order = np.argsort(key, kind="stable")  # by class, then cell, then index
    counts = np.bincount(key, minlength=offset)
    cell_start = np.zeros(offset + 1, dtype=np.int64)
    np.cumsum(counts, out=cell_start[1:])

    cols = [mu, rot, 1.0 / sc, op[:, None], r[:, None], m[:, None], rh[:, None]]
    cols += [sc[:, :1] * rot[:, [0, 3, 6]], sc[:, 1:] * rot[:, [1, 4, 7]]]  # s_u·t_u, s_v·t_v
    data = np.concatenate(cols, axis=1)[order]
    centre, radius = bounding_sphere(mu)
    return SurfelGrid(
        data=np.ascontiguousarray(data),
        centres=np.ascontiguousarray(
            np.concatenate([data[:, [0, 1, 2, 15, 16, 17, 14]], np.zeros((n, 1))], 1)
        ),
        orig=keep[order].astype(np.int64),
        cell_start=cell_start,
        cls_f=cls_f,
        cls_i=cls_i,
        r_typ=float(cls_f[np.argmax(np.bincount(cls, minlength=K)), 4]),
        r_max=float(r.max()),
        m_max=float(m.max()),
        sphere_c=centre,
        sphere_r=radius,
    )


def frustum_slopes(Ks: np.ndarray, width: int, height: int) -> np.ndarray:
    """Ray slopes (x/z, y/z) of the outermost pixel centres. Ks: [C, 3, 3] → [C, 4] (x0, x1, y0, y1)."""
    fx, fy, cx, cy = Ks[:, 0, 0], Ks[:, 1, 1], Ks[:, 0, 2], Ks[:, 1, 2]
    return np.stack(
        [(0.5 - cx) / fx, (width - 0.5 - cx) / fx, (0.5 - cy) / fy, (height - 0.5 - cy) / fy], axis=1
    )
