"""Batched torch backend of the fast depth renderer (CUDA hot path; CPU second opinion).

Per chunk of cameras: an exact culling mask over every (camera, surfel) pair, a stable sort of
the candidates by centre depth into a fixed-size padded list [C, K], then the whole
composite as dense [C, K, P] tensor ops (exclusive cumulative product of 1 − α along K gives
each surfel's transmittance; the stop rule of :mod:`gshoi.render.fast_depth` is evaluated on
the unstopped running sums and a pixel composites only before its first stop). No Python loop
runs per camera; on CUDA with the default budget a J2GS batch is a single chunk.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from gshoi.geometry import quaternion_to_matrix
from gshoi.render.culling import ALPHA_MAX, ALPHA_MIN, T_STOP, bounding_sphere, surfel_bounds

_PAR_EPS2 = 1e-16


def _possible(
    pc: Tensor,  # [C, N, 3] camera-space centres
    r: Tensor,  # [N]
    m: Tensor,  # [N]
    near: Tensor,  # [C, 1]
    far: Tensor,  # [C, 1]
    sl: Tensor,  # [C, 4] slopes x0, x1, y0, y1
    fx: Tensor,
    fy: Tensor,
    cx: Tensor,
    cy: Tensor,  # [C, 1] each
    W: int,
    H: int,
) -> Tensor:
    """Culling mask [C, N] with the same bounds as the numba kernel (see gshoi.render.culling)."""
    x, y, z = pc.unbind(-1)
    front = (z > near) & (r >= 0.0)
    zs = torch.where(front, z, torch.ones_like(z))
    px = fx * x / zs + cx
    py = fy * y / zs + cy
    dx = torch.clamp(0.5 - px, min=0.0) + torch.clamp(px - (W - 0.5), min=0.0)
    dy = torch.clamp(0.5 - py, min=0.0) + torch.clamp(py - (H - 0.5), min=0.0)
    ok2d = (z <= far) & (dx * dx + dy * dy <= m * m)
    h0 = torch.maximum(near, z - r)
    h1 = torch.minimum(far, z + r)
    x0, x1, y0, y1 = (sl[:, k : k + 1] for k in range(4))
    ok3d = (
        (h0 <= h1)
        & (x >= torch.minimum(x0 * h0, x0 * h1) - r)
        & (x <= torch.maximum(x1 * h0, x1 * h1) + r)
        & (y >= torch.minimum(y0 * h0, y0 * h1) - r)
        & (y <= torch.maximum(y1 * h0, y1 * h1) + r)
    )
    return front & (ok2d | ok3d)


@torch.no_grad()
def render_torch(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 2]
    opacities: Tensor,  # [N]
    viewmats: Tensor,  # [C, 4, 4]
    Ks: Tensor,  # [C, 3, 3]
    near: Tensor,  # [C]
    far: Tensor,  # [C]
    W: int,
    H: int,
    *,
    cull: bool = True,
    budget: int | None = None,
    depth_tol: float = 0.0,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """→ (depth_expected, depth_median, alpha) each [C, H, W], and candidates per camera [C].

    depth_tol: ε of the stop rule (metres); ≤ 0 stops on T < 1e-4 only.
    """
    dev, dt = means.device, means.dtype
    C, N, P = viewmats.shape[0], means.shape[0], W * H
    out = [torch.zeros(C, P, device=dev, dtype=dt) for _ in range(3)]
    counts = torch.zeros(C, dtype=torch.int64, device=dev)
    if C == 0 or N == 0:
        return *(o.reshape(C, H, W) for o in out), counts
    if budget is None:
        budget = (1 << 27) if dev.type == "cuda" else (1 << 22)
    rot = quaternion_to_matrix(quats)  # [N, 3, 3] columns t_u, t_v, n
    r3d, m2d = surfel_bounds(scales, opacities)
    fx, fy, cx, cy = Ks[:, 0, 0], Ks[:, 1, 1], Ks[:, 0, 2], Ks[:, 1, 2]
    ii = torch.arange(W, device=dev, dtype=dt) + 0.5
    jj = torch.arange(H, device=dev, dtype=dt) + 0.5
    pix_x = ii.repeat(H)  # [P] pixel p = j·W + i
    pix_y = jj.repeat_interleave(W)
    sl = torch.stack([(0.5 - cx) / fx, (W - 0.5 - cx) / fx, (0.5 - cy) / fy, (H - 0.5 - cy) / fy], 1)
    Rc, tc = viewmats[:, :3, :3], viewmats[:, :3, 3]
    # Depth bounds of the stop rule, as the numba kernel computes them (bounding sphere of the
    # centres that can ever be visible, largest 3D footprint radius).
    vis = r3d >= 0.0
    if bool(vis.any()):
        sc, sr = bounding_sphere(means[vis].detach().to("cpu", torch.float64).numpy())
        r_max = float(r3d.max())
    else:
        sc, sr, r_max = np.zeros(3), 0.0, 0.0
    zc = Rc[:, 2, :] @ torch.as_tensor(sc, dtype=dt, device=dev) + tc[:, 2]  # [C] sphere centre z
    zhi = torch.minimum(far, zc + (sr + r_max))  # [C]
    eps = depth_tol if depth_tol > 0.0 else -1.0

    # Pass 1: candidate masks and counts, in chunks that keep [c, N] within the budget.
    step = max(1, budget // max(N, 1))
    order_chunks = []
    for s in range(0, C, step):
        e = min(C, s + step)
        pc = torch.einsum("cij,nj->cni", Rc[s:e], means) + tc[s:e, None, :]
        z = pc[..., 2]
        if cull:
            mask = _possible(
                pc, r3d, m2d, near[s:e, None], far[s:e, None], sl[s:e],
                fx[s:e, None], fy[s:e, None], cx[s:e, None], cy[s:e, None], W, H,
            )  # fmt: skip
        else:
            mask = (z > near[s:e, None]) & (r3d >= 0.0)
        key = torch.where(mask, z, torch.full_like(z, torch.inf))
        order = torch.sort(key, dim=1, stable=True).indices  # ties keep index order
        cnt = mask.sum(dim=1)
        counts[s:e] = cnt
        kmax = int(cnt.max().item()) if e > s else 0
        order_chunks.append((s, e, order[:, :kmax], cnt))

    # Pass 2: composite [c, K, P] per chunk.
    for s0, e0, order, cnt in order_chunks:
        K = order.shape[1]
        if K == 0:
            continue
        step2 = max(1, budget // (K * P))
        for s in range(s0, e0, step2):
            e = min(e0, s + step2)
            idx = order[s - s0 : e - s0]  # [c, K]
            valid = torch.arange(K, device=dev)[None, :] < cnt[s - s0 : e - s0, None]
            _composite_chunk(
                means, rot, scales, opacities, idx, valid, Rc[s:e], tc[s:e], fx[s:e], fy[s:e],
                cx[s:e], cy[s:e], near[s:e], far[s:e], pix_x, pix_y, [o[s:e] for o in out],
                zhi[s:e], r_max, eps,
            )  # fmt: skip
    return *(o.reshape(C, H, W) for o in out), counts


def _composite_chunk(
    means, rot, scales, opac, idx, valid, R, t, fx, fy, cx, cy, near, far, pix_x, pix_y, outs, zhi, r_max, eps
):
    """Dense front-to-back composite of candidates idx: [c, K] into outs (3 × [c, P] views).

    zhi: [c] upper bound of any contributing z; r_max, eps: float (stop rule, fast_depth docstring).
    """
    mu = means[idx]  # [c, K, 3]
    pc = torch.einsum("cij,ckj->cki", R, mu) + t[:, None, :]
    rc = torch.einsum("cij,ckjl->ckil", R, rot[idx])  # [c, K, 3, 3] camera-space columns
    tu, tv, nn = rc[..., 0], rc[..., 1], rc[..., 2]  # [c, K, 3]
    rx = (pix_x[None, :] - cx[:, None]) / fx[:, None]  # [c, P]
    ry = (pix_y[None, :] - cy[:, None]) / fy[:, None]

    def dot_d(v: Tensor) -> Tensor:  # v: [c, K, 3] → d·v: [c, K, P]
        return v[..., 0:1] * rx[:, None, :] + v[..., 1:2] * ry[:, None, :] + v[..., 2:3]

    dn = dot_d(nn)
    pcn = (pc * nn).sum(-1, keepdim=True)
    pcu = (pc * tu).sum(-1, keepdim=True)
    pcv = (pc * tv).sum(-1, keepdim=True)
    dnorm2 = (rx * rx + ry * ry + 1.0)[:, None, :]
    par = dn * dn < _PAR_EPS2 * dnorm2
    th = pcn / torch.where(par, torch.ones_like(dn), dn)
    sc = scales[idx]
    uu = (th * dot_d(tu) - pcu) / sc[..., 0:1]
    vv = (th * dot_d(tv) - pcv) / sc[..., 1:2]
    rho3 = torch.where(par, torch.full_like(dn, torch.inf), uu * uu + vv * vv)
    cz = pc[..., 2:3]
    mx = fx[:, None, None] * pc[..., 0:1] / cz + cx[:, None, None]
    my = fy[:, None, None] * pc[..., 1:2] / cz + cy[:, None, None]
    rho2 = 2.0 * ((pix_x[None, None, :] - mx) ** 2 + (pix_y[None, None, :] - my) ** 2)
    use3 = rho3 <= rho2
    rho = torch.where(use3, rho3, rho2)
    z = torch.where(use3, th, cz.expand_as(th))
    a = (opac[idx][..., None] * torch.exp(-0.5 * rho)).clamp(max=ALPHA_MAX)
    keep = (a >= ALPHA_MIN) & (z >= near[:, None, None]) & (z <= far[:, None, None]) & valid[..., None]
    a = torch.where(keep, a, torch.zeros_like(a))
    T_after = torch.cumprod(1.0 - a, dim=1)
    T_before = torch.cat([torch.ones_like(T_after[:, :1]), T_after[:, :-1]], dim=1)
    # Stop rule on the unstopped running sums: a pixel stops before its first surfel k with
    # T < T_STOP, or T < ½ and T·max(zhi − D, D − zlo_k) < ε, D = Σwz/Σw of the surfels before k.
    w_all = a * T_before
    zero = torch.zeros_like(w_all[:, :1])
    sw_b = torch.cat([zero, torch.cumsum(w_all, 1)[:, :-1]], 1)
    swz_b = torch.cat([zero, torch.cumsum(w_all * torch.where(keep, z, torch.zeros_like(z)), 1)[:, :-1]], 1)
    zlo = torch.maximum(cz - r_max, near[:, None, None])  # [c, K, 1]
    zh = zhi[:, None, None]
    dz = torch.maximum(zh * sw_b - swz_b, swz_b - zlo * sw_b)
    stop = (T_before < T_STOP) | ((T_before < 0.5) & (T_before * dz < eps * sw_b))
    comp = keep & (torch.cumsum(stop.to(torch.int32), 1) == 0)
    w = torch.where(comp, a * T_before, torch.zeros_like(a))
    sw = w.sum(1)
    swz = (w * torch.where(comp, z, torch.zeros_like(z))).sum(1)
    depth = torch.where(sw > 0, swz / torch.where(sw > 0, sw, torch.ones_like(sw)), torch.zeros_like(sw))
    T_final = torch.where(comp, 1.0 - a, torch.ones_like(a)).prod(1)
    hit = comp & (T_after < 0.5)
    first = hit.to(torch.int8).argmax(dim=1, keepdim=True)  # [c, 1, P]
    med = torch.gather(z, 1, first).squeeze(1)
    med = torch.where(hit.any(1), med, torch.zeros_like(med))
    outs[0].copy_(depth)
    outs[1].copy_(med)
    outs[2].copy_(1.0 - T_final)
