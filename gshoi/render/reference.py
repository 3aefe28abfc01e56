"""Reference 2DGS rasteriser: plain, differentiable torch (CPU and CUDA).

Why: it is the ground truth that the fast depth renderer is tested against, and the
differentiable renderer used to fit object surfels. It favours obvious correctness over
speed, but only evaluates each surfel on the pixels of its exact screen footprint, in
chunks of image rows, so that a 256×256 view of 30k surfels renders on a CPU in seconds.

Semantics (shared with :mod:`gshoi.render.fast_depth`; see ``docs/rendering.md``)
----------------------------------------------------------------------------------
Per pixel ray ``d`` (camera space, through the pixel centre) and surfel ``i`` with centre
``p``, tangents ``t_u, t_v`` (rotation columns 0, 1), normal ``n`` (column 2) and scales
``s_u, s_v``:

* ``λ = (n·p)/(n·d)``, hit ``h = λ d`` (camera z of the hit is ``λ``);
  ``u = (h − p)·t_u / s_u``, ``v = (h − p)·t_v / s_v``, ``ρ3d = u² + v²``. Rays with
  ``|n·d| < 1e-8 |d|`` use the screen term only (``ρ3d = ∞``).
* Low-pass filter: ``ρ2d = 2 |pixel − projected centre|²`` (pixels); ``ρ = min(ρ3d, ρ2d)``.
  The depth ``z_i`` is ``λ`` when ``ρ3d ≤ ρ2d``, else the centre's camera z.
* ``α_i = min(0.99, o_i exp(−ρ/2))``; skipped if ``α_i < 1/255``, ``z_i < near`` or
  ``z_i > far``; surfels whose centre has camera z ≤ near are skipped for the whole camera.
* Front to back by centre camera z (ties by index): ``w_i = α_i T_i``, ``T_1 = 1``,
  ``T_{i+1} = T_i (1 − α_i)``. A pixel stops once ``T < 1e-4``; the surfel that brings T
  below 1e-4 is still composited.
* ``rgb = Σ w_i c_i + T_final · background``; ``alpha = Σ w_i = 1 − T_final``;
  expected depth ``Σ w_i z_i / Σ w_i`` (0 where nothing is composited); median depth is
  ``z_i`` of the first composited surfel after which ``T < 0.5`` (0 if T never drops
  below 0.5); normals ``Σ w_i n_i`` in **world** space, each ``n_i`` flipped per surfel to
  face the camera (``n·p_cam < 0``), as 2DGS does.
* Depth distortion ``Σ_{i<j} w_i w_j (z_i − z_j)² = alpha · Σ w_i (z_i − D)²`` (D the expected
  depth): how far the pixel's weight is spread in depth, the squared form of 2DGS's distortion
  regulariser (order-free, so no sort by hit depth is needed). 0 for a single layer.

Culling is exact: a surfel only matters where ``ρ ≤ r² = 2 ln(255 o)`` (else α < 1/255),
i.e. inside the perspective projection of the ellipse ``u² + v² ≤ r²`` (bounded by its
dual conic) or the screen disk of radius ``r/√2`` px. Each surfel is paired with the
pixels of that footprint's bounding box (plus 0.05 px), so culled and unculled renders
agree to rounding; ellipses reaching behind the camera get the whole image.

Implementation: (pixel, surfel) pairs are sorted by pixel, then by depth rank; per pixel
the transmittance is ``exp`` of a segmented float64 running sum of ``log(1 − α)``, and the
per-pixel sums are ``index_add``s, so every step is a plain differentiable torch op.
Gradients flow to means, quats, scales, opacities and colours (and background); the
thresholds (α cap, 1/255 skip, T stop, near/far) are piecewise constant, as in 2DGS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from gshoi.errors import ShapeError
from gshoi.geometry import quaternion_to_matrix
from gshoi.render.camera import Cameras

if TYPE_CHECKING:  # pragma: no cover
    from gshoi.gaussians import Gaussians

__all__ = [
    "ALPHA_MAX",
    "ALPHA_MIN",
    "LOWPASS",
    "PARALLEL_EPS",
    "T_STOP",
    "RenderOutput",
    "footprint_boxes",
    "rasterize",
    "rasterize_gaussians",
]

ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_STOP = 1e-4
T_MEDIAN = 0.5
LOWPASS = 2.0  # ρ2d = LOWPASS · |Δpixel|², a screen Gaussian of σ = √2/2 px
PARALLEL_EPS = 1e-8

# Packed per-(camera, surfel) features: 9 ray-dot coefficients, n·p, p·tu/su, p·tv/sv,
# projected centre (x, y), centre z, opacity.
_NP, _BU, _BV, _CX, _CY, _Z, _O = 9, 10, 11, 12, 13, 14, 15
_NFEAT = 16
_BOX_MARGIN = 0.05  # px


@dataclass
class RenderOutput:
    """Rendered images of C cameras."""

    rgb: Tensor  # [C, H, W, D] (D = 3 for RGB)  Σ w_i c_i + T_final · background
    alpha: Tensor  # [C, H, W]  Σ w_i = 1 − T_final
    depth_expected: Tensor  # [C, H, W]  Σ w_i z_i / Σ w_i, 0 where alpha == 0
    depth_median: Tensor  # [C, H, W]  z of the surfel after which T < 0.5, else 0
    normals: Tensor  # [C, H, W, 3]  Σ w_i n_i (world frame, facing the camera)
    distortion: Tensor  # [C, H, W]  Σ_{i<j} w_i w_j (z_i − z_j)² (m²)


def _check_inputs(means, quats, scales, opacities, colors, cameras) -> int:
    if not isinstance(cameras, Cameras):
        raise ShapeError(f"cameras must be a gshoi.render.camera.Cameras, got {type(cameras).__name__}")
    if means.ndim != 2 or means.shape[1] != 3:
        raise ShapeError(f"means must have shape [N, 3], got {tuple(means.shape)}")
    N = means.shape[0]
    for name, t, shape in (
        ("quats", quats, (N, 4)),
        ("scales", scales, (N, 2)),
        ("opacities", opacities, (N,)),
    ):
        if tuple(t.shape) != shape:
            raise ShapeError(f"{name} must have shape {list(shape)}, got {tuple(t.shape)}")
    ok = colors.ndim == 2 and colors.shape[0] == N
    ok |= colors.ndim == 3 and colors.shape[:2] == (len(cameras), N)
    if not ok:
        raise ShapeError(f"colors must have shape [N, D] or [C, N, D] with N={N}, got {tuple(colors.shape)}")
    if not means.is_floating_point():
        raise ShapeError("means must be a floating-point tensor")
    return N


def _surfel_frames(means, quats, scales, cams: Cameras) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Camera-space centres p [C,N,3], scaled tangents su·tu, sv·tv [C,N,3] and normals n [C,N,3]."""
    R, t = cams.viewmats[:, :3, :3], cams.viewmats[:, :3, 3]
    rot = quaternion_to_matrix(quats)  # [N, 3, 3]
    p = torch.einsum("cij,nj->cni", R, means) + t[:, None]
    rc = torch.einsum("cij,njk->cnik", R, rot)  # [C, N, 3, 3]
    return p, rc[..., 0] * scales[None, :, :1], rc[..., 1] * scales[None, :, 1:], rc[..., 2]


@torch.no_grad()
def footprint_boxes(
    p: Tensor, su_tu: Tensor, sv_tv: Tensor, opacities: Tensor, cams: Cameras
) -> tuple[Tensor, Tensor, Tensor]:
    """Exact screen footprints (pixel-centre index boxes) of surfels in C cameras.

    p, su_tu, sv_tv: [C, N, 3] camera space; opacities: [N]. Returns ``(lo [C,N,2], hi [C,N,2],
    live [C,N])``: integer (column, row) index ranges (inclusive, padded by one pixel, clamped
    to the image) of the pixels where the surfel can reach α ≥ 1/255, and whether it can
    contribute at all (centre in front of near, opacity ≥ 1/255, on screen, not beyond far).
    Ellipses reaching behind the camera get the whole image.
    """
    f64 = torch.float64
    p, a, b = p.to(f64), su_tu.to(f64), sv_tv.to(f64)
    K = cams.Ks.to(f64)[:, None]  # [C, 1, 3, 3]
    near, far = cams.near.to(f64)[:, None], cams.far.to(f64)[:, None]
    o = opacities.to(f64)[None]
    live = (p[..., 2] > near) & (o >= ALPHA_MIN)
    r2 = 2.0 * torch.log((255.0 * o).clamp_min(1.0))  # ρ cut-off: α ≥ 1/255 ⇔ ρ ≤ r²
    # Ellipse {p + u·a + v·b : u² + v² ≤ r²}; image dual conic C* = M diag(r², r², −1) Mᵀ, M = K[a b p].
    M = K @ torch.stack([a, b, p], dim=-1)  # [C, N, 3, 3]
    Q = torch.stack([r2.expand_as(p[..., 0]), r2.expand_as(p[..., 0]), -torch.ones_like(p[..., 0])], -1)
    Cs = (M * Q[..., None, :]) @ M.transpose(-1, -2)
    c22 = Cs[..., 2, 2]
    zext = torch.sqrt(r2 * (a[..., 2] ** 2 + b[..., 2] ** 2))
    bounded = (p[..., 2] - zext > 0) & (c22 < 0)  # the whole ellipse is in front of the camera
    live &= ~(p[..., 2] - zext > far)  # every hit and the centre lie beyond far
    safe = torch.where(bounded, c22, -torch.ones_like(c22))
    centre_e = torch.stack([Cs[..., 0, 2], Cs[..., 1, 2]], -1) / safe[..., None]
    disc = torch.stack(
        [Cs[..., 0, 2] ** 2 - Cs[..., 0, 0] * c22, Cs[..., 1, 2] ** 2 - Cs[..., 1, 1] * c22], -1
    )
    half_e = torch.sqrt(disc.clamp_min(0.0)) / safe.abs()[..., None]
    inf = torch.full_like(centre_e, math.inf)
    lo_e = torch.where(bounded[..., None], centre_e - half_e, -inf)
    hi_e = torch.where(bounded[..., None], centre_e + half_e, inf)
    # Screen disk of the low-pass term: 2|Δ|² ≤ r².
    z = torch.where(live, p[..., 2], torch.ones_like(p[..., 2]))
    xy = (K[..., :2, :] @ p.unsqueeze(-1)).squeeze(-1) / z[..., None]
    rad = torch.sqrt(r2 / LOWPASS)[..., None]
    lo = torch.minimum(lo_e, xy - rad)
    hi = torch.maximum(hi_e, xy + rad)
    size = torch.tensor([cams.width, cams.height], dtype=f64, device=p.device)
    # Pixel index i has its centre at i + 0.5; a 0.05 px margin absorbs rounding (float32 ρ
    # is accurate to ~1e-6 relative, far inside it).
    lo_i = torch.ceil(torch.minimum(lo.clamp_min(-2.0), size + 2.0) - 0.5 - _BOX_MARGIN)
    hi_i = torch.floor(torch.minimum(hi.clamp_min(-2.0), size + 2.0) - 0.5 + _BOX_MARGIN)
    lo_i = torch.maximum(lo_i, torch.zeros_like(lo_i))
    hi_i = torch.minimum(hi_i, size - 1.0)
    live &= (lo_i <= hi_i).all(-1)
    return lo_i.long(), hi_i.long(), live


def _pair_chunks(lo: Tensor, hi: Tensor, live: Tensor, H: int, max_pairs: int):
    """Split the image rows of all cameras into chunks of at most ~max_pairs (pixel, surfel) pairs.

    lo, hi: [C, N, 2] inclusive pixel boxes; live: [C, N]. Yields ``(cam, sid, x0, x1, y0, y1)``
    per chunk: the live (camera, surfel) entries whose boxes meet the chunk's rows, with their
    rows clipped to it (global row = camera · H + row, so a chunk may span cameras).
    """
    cam, sid = torch.nonzero(live, as_tuple=True)
    x0, y0 = lo[cam, sid].unbind(-1)
    x1, y1 = hi[cam, sid].unbind(-1)
    g0, g1 = cam * H + y0, cam * H + y1  # global rows
    R = live.shape[0] * H
    bw = x1 - x0 + 1
    diff = torch.zeros(R + 1, dtype=torch.long, device=lo.device)
    diff.index_add_(0, g0, bw)
    diff.index_add_(0, g1 + 1, -bw)
    cum = torch.cumsum(torch.cumsum(diff[:R], 0), 0).tolist()  # pairs in rows [0, r]
    r0 = 0
    while r0 < R:
        base = cum[r0 - 1] if r0 else 0
        r1 = r0 + 1
        lo_r, hi_r = r0 + 1, R
        while lo_r < hi_r:  # largest r1 with pairs(r0..r1-1) <= max_pairs (bisection on cum)
            mid = (lo_r + hi_r + 1) // 2
            if cum[mid - 1] - base <= max_pairs:
                lo_r = mid
            else:
                hi_r = mid - 1
        r1 = max(r1, lo_r)
        sel = (g0 < r1) & (g1 >= r0)
        yield (
            cam[sel], sid[sel], x0[sel], x1[sel],
            torch.clamp(g0[sel], min=r0) - cam[sel] * H, torch.clamp(g1[sel], max=r1 - 1) - cam[sel] * H,
        )  # fmt: skip
        r0 = r1


def _pairs(cam, sid, x0, x1, y0, y1, rank, N: int, H: int, W: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Every (pixel, surfel) pair inside the boxes, sorted by pixel then front-to-back rank.

    Returns ``pix [M]`` (group-local pixel id ``(c·H + y)·W + x``), ``g [M]`` (``c·N + surfel``)
    and the pixel column/row ``x, y [M]``.
    """
    bw = x1 - x0 + 1
    reps = bw * (y1 - y0 + 1)
    ent = torch.stack([x0, y0, bw, torch.cumsum(reps, 0) - reps, cam * N + sid, rank[cam, sid]], 1)
    e = ent[torch.repeat_interleave(torch.arange(len(reps), device=cam.device), reps)]  # [M, 6]
    k = torch.arange(len(e), device=cam.device) - e[:, 3]
    x = e[:, 0] + k % e[:, 2]
    y = e[:, 1] + k // e[:, 2]
    pix = (e[:, 4] // N * H + y) * W + x
    order = torch.sort(pix * N + e[:, 5]).indices
    return pix[order], e[order, 4], x[order], y[order]


def _composite(f: Tensor, x: Tensor, y: Tensor, dnorm: Tensor, nearfar: Tensor, seg: Tensor, S: int):
    """Front-to-back compositing of M sorted (pixel, surfel) pairs into S pixels.

    f: 16 rows [M] of packed features (see ``_render_group``) of each pair's surfel in its
    camera; x, y: [M] pixel indices; dnorm: [M] |ray|; nearfar: [M, 2]; seg: [M] pixel slot in
    0..S-1 (pairs sorted by slot, then depth). Returns per-pair weights w [M], depths z [M]
    and the median pair index per slot [S] (M where T never drops below 0.5).
    """
    cx_n, cx_u, cx_v, cy_n, cy_u, cy_v, c1_n, c1_u, c1_v, n_p, b_u, b_v, cx, cy, zc, o = f
    px = x.to(o.dtype) + 0.5
    py = y.to(o.dtype) + 0.5
    # Ray dots n·d, (tu/su)·d, (tv/sv)·d with d = Kinv (px, py, 1): affine in the pixel centre.
    dn = cx_n * px + cy_n * py + c1_n
    du = cx_u * px + cy_u * py + c1_u
    dv = cx_v * px + cy_v * py + c1_v
    parallel = dn.abs() < PARALLEL_EPS * dnorm
    lam = n_p / torch.where(parallel, torch.ones_like(dn), dn)  # camera z of the plane hit
    u = lam * du - b_u
    v = lam * dv - b_v
    rho3 = torch.where(parallel, torch.full_like(u, math.inf), u * u + v * v)
    dx = px - cx
    dy = py - cy
    rho2 = LOWPASS * (dx * dx + dy * dy)
    use3 = rho3 <= rho2
    rho = torch.where(use3, rho3, rho2)
    z = torch.where(use3, lam, zc)
    alpha = (o * torch.exp(-0.5 * rho)).clamp(max=ALPHA_MAX)
    valid = (alpha >= ALPHA_MIN) & (z >= nearfar[:, 0]) & (z <= nearfar[:, 1])
    a = torch.where(valid, alpha, torch.zeros_like(alpha))
    # Transmittance per pixel segment, in log space with a float64 running sum:
    # log T_i = Σ_{j<i in the pixel} log(1 − a_j).
    la = torch.log1p(-a).double()
    cs = torch.cumsum(la, 0)
    first = torch.ones_like(seg, dtype=torch.bool)
    first[1:] = seg[1:] != seg[:-1]
    base = (cs - la)[first][seg]  # running sum before each pixel's first pair
    T = torch.exp(cs - la - base).to(a.dtype)  # before pair i
    T_after = torch.exp(cs - base).to(a.dtype)
    active = T >= T_STOP
    w = torch.where(active, a * T, torch.zeros_like(a))
    M = len(seg)
    crossed = active & valid & (T_after < T_MEDIAN)
    idx = torch.where(crossed, torch.arange(M, device=seg.device), torch.full_like(seg, M))
    med = torch.full((S,), M, dtype=torch.long, device=seg.device).scatter_reduce(0, seg, idx, "amin")
    return w, z, med


def _render_group(means, quats, scales, opacities, colors, cams: Cameras, bg, cull, max_pairs):
    """Render a group of cameras; returns flat per-pixel outputs over [C·H·W]."""
    C, N = len(cams), means.shape[0]
    H, W = cams.height, cams.width
    D = colors.shape[-1]
    dtype, dev = means.dtype, means.device
    acc = torch.zeros(C * H * W, dtype=dtype, device=dev)
    rgb = bg.expand(C, H * W, D).reshape(C * H * W, D)
    depth, med = torch.zeros_like(acc), torch.zeros_like(acc)
    nrm = torch.zeros(C * H * W, 3, dtype=dtype, device=dev)
    dist = torch.zeros_like(acc)
    if N == 0:
        return acc, rgb, depth, med, nrm, dist

    p, a, b, n = _surfel_frames(means, quats, scales, cams)
    lo, hi, live = footprint_boxes(p, a, b, opacities, cams)
    if not cull:  # every pixel for every surfel that the semantics do not skip outright
        lo = torch.zeros_like(lo)
        hi = torch.tensor([W - 1, H - 1], device=dev).expand_as(hi)
        live = (p[..., 2] > cams.near[:, None]) & (opacities >= ALPHA_MIN)[None]
    order = torch.sort(p[..., 2].detach(), dim=1, stable=True).indices  # front to back, ties by index
    rank = torch.empty_like(order)
    rank.scatter_(1, order, torch.arange(N, device=dev).expand(C, N).contiguous())

    # Packed features (Kinv folded in, so ray dots are affine in the pixel centre (px, py)).
    Kinv = torch.linalg.inv(cams.Ks)[:, None]  # [C, 1, 3, 3]
    au = a / (a * a).sum(-1, keepdim=True)  # tu/su (a = su·tu)
    av = b / (b * b).sum(-1, keepdim=True)
    lin = torch.stack([n, au, av], -1)  # [C, N, 3 (xyz), 3 (n, au, av)]
    coef = Kinv.transpose(-1, -2) @ lin  # row j: coefficient of (px, py, 1)[j]
    z = p[..., 2]
    zs = torch.where(z > cams.near[:, None], z, torch.ones_like(z))
    xy = (cams.Ks[:, None, :2, :] @ p.unsqueeze(-1)).squeeze(-1) / zs[..., None]
    col = (colors.expand(C, N, D) if colors.ndim == 2 else colors).reshape(C, N, D)
    n_world = quaternion_to_matrix(quats)[:, :, 2]  # normals in world space, flipped to face each camera
    flip = torch.where((n * p).sum(-1) > 0, -1.0, 1.0).to(dtype)  # [C, N]
    table = torch.cat(
        [
            coef.reshape(C, N, 9),
            (n * p).sum(-1, keepdim=True),
            (au * p).sum(-1, keepdim=True),
            (av * p).sum(-1, keepdim=True),
            xy,
            z[..., None],
            opacities.expand(C, N)[..., None],
            col,
            flip[..., None] * n_world[None],
        ],
        dim=-1,
    ).reshape(C * N, _NFEAT + D + 3)
    table = table.t().contiguous()  # [F, C·N]: one gather per chunk, rows unbound cheaply
    dnorm_pix = cams.camera_rays().norm(dim=-1).reshape(-1)  # [C·H·W]
    nearfar = torch.stack([cams.near, cams.far], -1)

    out_pix, outs = [], []
    for chunk in _pair_chunks(lo, hi, live, H, max_pairs):
        pix, g, x, y = _pairs(*chunk, rank, N, H, W)
        if len(pix) == 0:
            continue
        upix, seg = torch.unique_consecutive(pix, return_inverse=True)
        S = len(upix)
        rows = table.index_select(1, g).unbind(0)  # F rows of [M]
        w, z, first = _composite(rows[:_NFEAT], x, y, dnorm_pix[pix], nearfar[g // N], seg, S)
        zero = torch.zeros(S, dtype=dtype, device=dev)
        a_pix = zero.index_add(0, seg, w)
        wc = torch.stack([w * r for r in rows[_NFEAT : _NFEAT + D]], 1)
        c_pix = torch.zeros(S, D, dtype=dtype, device=dev).index_add(0, seg, wc)
        c_pix = c_pix + (1.0 - a_pix)[:, None] * bg.reshape(-1, D)[upix // (H * W)]  # T_final · background
        hit = a_pix > 0
        zsum = zero.index_add(0, seg, w * z)
        d_pix = torch.where(hit, zsum / torch.where(hit, a_pix, torch.ones_like(a_pix)), zero)
        has = first < len(pix)
        m_pix = torch.where(has, z[first.clamp(max=len(pix) - 1)], zero)
        wn = torch.stack([w * r for r in rows[_NFEAT + D :]], 1)
        n_pix = torch.zeros(S, 3, dtype=dtype, device=dev).index_add(0, seg, wn)
        dz = z - d_pix[seg]  # about the expected depth: no cancellation of Σwz² − (Σwz)²/Σw
        v_pix = a_pix * zero.index_add(0, seg, w * dz * dz)
        out_pix.append(upix)
        outs.append((a_pix, c_pix, d_pix, m_pix, n_pix, v_pix))
    if not out_pix:
        return acc, rgb, depth, med, nrm, dist
    idx = torch.cat(out_pix)
    cols = [torch.cat([o[j] for o in outs]) for j in range(6)]
    acc = acc.index_put((idx,), cols[0])
    rgb = rgb.index_put((idx,), cols[1])
    depth = depth.index_put((idx,), cols[2])
    med = med.index_put((idx,), cols[3])
    nrm = nrm.index_put((idx,), cols[4])
    dist = dist.index_put((idx,), cols[5])
    return acc, rgb, depth, med, nrm, dist


def rasterize(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    cameras: Cameras,
    *,
    background: Tensor | None = None,
    cull: bool = True,
    max_pairs: int = 1 << 21,
    camera_chunk: int | None = None,
) -> RenderOutput:
    """Render 2D Gaussian surfels (module docstring semantics), differentiably.

    means: [N, 3] world; quats: [N, 4] (w, x, y, z), normalised inside; scales: [N, 2]
    (activated, metres); opacities: [N] in (0, 1); colors: [N, D] or per camera [C, N, D];
    background: [D] or [C, D] (default black). Each surfel is paired with the pixels of its
    exact footprint box (``cull=False``: every pixel, for tests); pairs are evaluated in
    chunks of whole image rows holding about ``max_pairs`` pairs (a single row may exceed
    it); ``camera_chunk`` cameras are set up together
    (default: as many as keep C·N ≤ 2²⁰). Works on any device; follows ``means``' dtype.
    """
    N = _check_inputs(means, quats, scales, opacities, colors, cameras)
    dtype, dev = means.dtype, means.device
    cams = cameras.to(device=dev, dtype=dtype)
    C, H, W = len(cams), cams.height, cams.width
    D = colors.shape[-1]
    if int(max_pairs) < 1:
        raise ShapeError(f"max_pairs must be a positive number of (pixel, surfel) pairs, got {max_pairs}")
    if background is None:
        bg = torch.zeros(C, 1, D, dtype=dtype, device=dev)
    else:
        bg = torch.as_tensor(background, dtype=dtype, device=dev)
        if bg.shape == (D,):
            bg = bg.expand(C, 1, D)
        elif bg.shape == (C, D):
            bg = bg[:, None]
        else:
            raise ShapeError(f"background must have shape [{D}] or [{C}, {D}], got {tuple(bg.shape)}")
    chunk = camera_chunk or max(1, (1 << 20) // max(1, N))
    results = []
    for c0 in range(0, C, chunk):
        sl = slice(c0, min(C, c0 + chunk))
        col = colors if colors.ndim == 2 else colors[sl]
        results.append(
            _render_group(means, quats, scales, opacities, col, cams[sl], bg[sl], cull, int(max_pairs))
        )
    acc, rgb, depth, med, nrm, dist = (torch.cat([r[j] for r in results]) for j in range(6))
    return RenderOutput(
        rgb=rgb.reshape(C, H, W, D),
        alpha=acc.reshape(C, H, W),
        depth_expected=depth.reshape(C, H, W),
        depth_median=med.reshape(C, H, W),
        normals=nrm.reshape(C, H, W, 3),
        distortion=dist.reshape(C, H, W),
    )


def rasterize_gaussians(g: Gaussians, cameras: Cameras, *, view_dependent: bool = True, **kw) -> RenderOutput:
    """Render a :class:`gshoi.gaussians.Gaussians` with :func:`rasterize` (``kw`` passed on).

    Colours are the DC term, or with ``view_dependent`` and SH degree > 0 all SH bands
    evaluated per camera from its centre.
    """
    if view_dependent and g.sh_degree > 0:
        colors = torch.stack([g.colors_from(c) for c in cameras.centers.to(g.means)])  # [C, N, 3]
    else:
        colors = g.colors
    return rasterize(g.means, g.quats, g.scales, g.opacities, colors, cameras, **kw)
