"""The J2GS representation (paper Eqs. 4–8) as diffusion features.

Context (:meth:`J2GSRepresentation.context`), for a window of joints J [F, 21, 3]:

1. anchors a_i, i < A, from Eq. 5 (:mod:`gshoi.reprs.anchor_selection`);
2. one joint camera per (f, k, i) at J_f^k looking at a_i (Eq. 6), ``size``×``size`` px,
   ``fov_deg`` horizontal field of view, near/far planes ``near``/``far``;
3. the object Gaussians splatted into all F·21·A cameras in one
   :func:`gshoi.render.fast_depth.render_depth` call (numba on CPU, torch on CUDA), the
   expected (or median) depth unprojected to surface points P (Eq. 7);
4. per (f, k, i): the surface point P̄ = mean of the hit pixels' points, or the anchor
   centre a_i when no pixel hit anything (documented fallback), and the hit fraction.

Features (:meth:`encode`), C = 5, all lengths divided by the fixed L = :data:`LENGTH_SCALE`::

    x[..., 0:3] = (J − P̄) / L               mean over hit pixels of R = J − P (Eq. 8)
    x[..., 3]   = D / L, D = mean over all pixels of ‖R‖, R = 0 where nothing rendered (Eq. 8)
    x[..., 4]   = hit fraction (0…1), a property of the context

Decoding (:meth:`decode`): J = Σ_i w_i (P̄_i + L·x_i[0:3]) with weights w from the context
only, so it is the exact inverse of encode for any joints and any weights summing to 1.
The weights favour anchors the camera actually sees: w ∝ hit_frac · exp(−‖P̄ − a_i‖² / 2σ²),
σ = ``weight_sigma`` (5 mm; 0 = plain mean). Where the ray to an anchor is blocked by
another part of the object, P̄ is far from a_i and moves a lot when the joint moves, so
such anchors decode the noisy-context case worst (docs/j2gs.md: 11.2 → 7.2 mm). At
inference the context comes from the noisy joints, so P̄ is seen from slightly wrong
places; :meth:`decode_refined` rebuilds the context at the decoded joints (same anchors)
and decodes again (docs/j2gs.md measures whether it helps).
"""

from __future__ import annotations

import time
from typing import Any

import torch
from torch import Tensor

from gshoi.errors import GshoiError
from gshoi.reprs.anchor_offsets import LENGTH_SCALE
from gshoi.reprs.anchor_selection import T_C, select_anchors
from gshoi.reprs.base import NUM_JOINTS, ReprContext, check_features, check_joints, gaussians_like

__all__ = ["J2GSRepresentation", "j2gs_distance", "surface_points"]

_DEPTHS = ("expected", "median")
#: The one default joint-camera setting (what the shipped checkpoints use; docs/j2gs.md measures it).
DEFAULT_SIZE, DEFAULT_FOV_DEG, DEFAULT_NEAR, DEFAULT_FAR = 8, 8.0, 1e-3, 1.0


def surface_points(
    eyes: Tensor,  # [C, 3]
    targets: Tensor,  # [C, 3]
    gaussians,
    *,
    size: int,
    fov_deg: float,
    near: float,
    far: float,
    depth: str = "expected",
    backend: str = "auto",
) -> tuple[Tensor, Tensor, dict[str, float]]:
    """Render joint cameras eyes→targets and unproject: points [C, P, 3] (eye where no hit), hit [C, P]."""
    from gshoi.render.fast_depth import joint_cameras, render_depth

    t0 = time.perf_counter()
    close = (targets - eyes).norm(dim=-1) < 1e-6  # a joint exactly on an anchor centre: look along x
    if bool(close.any()):
        targets = torch.where(close[:, None], eyes + torch.tensor([1e-3, 0, 0]).to(eyes), targets)
    cams = joint_cameras(eyes, targets, fov_deg=fov_deg, size=size, near=near, far=far)
    g = gaussians
    out = render_depth(g.means, g.quats, g.scales, g.opacities, cams, backend=backend)
    t1 = time.perf_counter()
    z = out.depth_expected if depth == "expected" else out.depth_median
    # Unproject (Eq. 7) with the one K all cameras share: cheaper than Cameras.unproject's per-camera inverse.
    d_cam = cams[0].camera_rays()[0]  # [H, W, 3], camera z = 1
    d_world = torch.einsum("cji,hwj->chwi", cams.viewmats[:, :3, :3], d_cam)  # Rᵀ d
    pts = eyes[:, None, None, :] + z.unsqueeze(-1) * d_world  # [C, H, W, 3]
    hit = z > 0
    pts = torch.where(hit[..., None], pts, eyes[:, None, None, :].expand_as(pts))
    C = eyes.shape[0]
    t2 = time.perf_counter()
    return pts.reshape(C, -1, 3), hit.reshape(C, -1), {"render_s": t1 - t0, "unproject_s": t2 - t1}


def j2gs_distance(
    joints: Tensor,  # [C, 3] query points
    anchors: Tensor,  # [C, 3] anchor centres
    gaussians,
    *,
    size: int = DEFAULT_SIZE,
    fov_deg: float = DEFAULT_FOV_DEG,
    near: float = DEFAULT_NEAR,
    far: float = DEFAULT_FAR,
    backend: str = "auto",
) -> Tensor:
    """J2GS distance D (m) → [C]: mean over the joint camera's pixels of ‖J − P‖, P = J where
    nothing renders (Eqs. 6–8; paper Fig. 4 plots it, :mod:`gshoi.reprs.fig4`)."""
    pts, _, _ = surface_points(
        joints, anchors, gaussians, size=size, fov_deg=fov_deg, near=near, far=far, backend=backend
    )
    return (joints[:, None, :] - pts).norm(dim=-1).mean(-1)


class J2GSRepresentation:
    """Joints relative to the splatted surface of the object Gaussians (module docstring)."""

    name = "j2gs"
    channels = 5

    def __init__(
        self,
        n_anchors: int = 25,
        size: int = DEFAULT_SIZE,
        fov_deg: float = DEFAULT_FOV_DEG,
        near: float = DEFAULT_NEAR,
        far: float = DEFAULT_FAR,
        depth: str = "expected",
        t_c: float = T_C,
        scale: float = LENGTH_SCALE,
        backend: str = "auto",
        weight_sigma: float = 0.005,
    ) -> None:
        if depth not in _DEPTHS:
            raise GshoiError(f"j2gs depth must be one of {_DEPTHS}, got {depth!r}")
        if int(n_anchors) < 1 or int(size) < 1 or not (0 < fov_deg < 170) or not (0 < near < far):
            raise GshoiError(
                f"invalid j2gs settings: n_anchors={n_anchors}, size={size}, fov_deg={fov_deg}, "
                f"near={near}, far={far} (need n_anchors, size ≥ 1, 0 < fov_deg < 170, 0 < near < far)"
            )
        if not weight_sigma >= 0:
            raise GshoiError(f"j2gs weight_sigma must be ≥ 0 (0 = plain mean), got {weight_sigma}")
        self.weight_sigma = float(weight_sigma)
        if not t_c > 0 or not scale > 0:
            raise GshoiError(f"j2gs t_c and scale must be positive, got {t_c}, {scale}")
        self.num_anchors, self.size, self.fov_deg = int(n_anchors), int(size), float(fov_deg)
        self.near, self.far, self.depth = float(near), float(far), depth
        self.t_c, self.scale, self.backend = float(t_c), float(scale), backend

    @property
    def config(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "n_anchors": self.num_anchors,
            "size": self.size,
            "fov_deg": self.fov_deg,
            "near": self.near,
            "far": self.far,
            "depth": self.depth,
            "t_c": self.t_c,
            "scale": self.scale,
            "backend": self.backend,
            "weight_sigma": self.weight_sigma,
        }

    def __repr__(self) -> str:
        return f"J2GSRepresentation({self.config})"

    def context(
        self,
        joints: Tensor,  # [F, 21, 3]
        gaussians,
        *,
        generator: torch.Generator | None = None,
        anchor_idx: Tensor | None = None,
    ) -> ReprContext:
        """Anchors (Eq. 5, or the given ``anchor_idx`` [A]) and the surface points seen from ``joints``."""
        J = check_joints(joints)
        g = gaussians_like(gaussians, J)
        t0 = time.perf_counter()
        near_count = -1
        if anchor_idx is None:
            sel = select_anchors(J, g.means, self.num_anchors, t_c=self.t_c, generator=generator)
            anchor_idx, near_count = sel.index, sel.near_count
        idx = torch.as_tensor(anchor_idx, dtype=torch.long, device=J.device)
        anchors, normals = g.means[idx], g.normals[idx]
        t1 = time.perf_counter()
        F, A = J.shape[0], idx.shape[0]
        eyes = J[:, :, None, :].expand(F, NUM_JOINTS, A, 3).reshape(-1, 3)
        targets = anchors[None, None].expand(F, NUM_JOINTS, A, 3).reshape(-1, 3)
        pts, hit, times = surface_points(
            eyes, targets, g, size=self.size, fov_deg=self.fov_deg, near=self.near, far=self.far,
            depth=self.depth, backend=self.backend,
        )  # fmt: skip
        P = pts.shape[1]
        pts, hit = pts.reshape(F, NUM_JOINTS, A, P, 3), hit.reshape(F, NUM_JOINTS, A, P)
        count = hit.sum(-1)  # [F, 21, A]
        mean_hit = (pts * hit[..., None]).sum(-2) / count.clamp_min(1)[..., None]
        surface = torch.where((count > 0)[..., None], mean_hit, anchors[None, None].expand_as(mean_hit))
        hit_frac = count.to(J.dtype) / P
        if self.weight_sigma > 0:
            dev = (surface - anchors[None, None]).norm(dim=-1)
            w = hit_frac * torch.exp(-0.5 * (dev / self.weight_sigma) ** 2) + 1e-6
        else:
            w = torch.ones_like(hit_frac)
        w = w / w.sum(-1, keepdim=True)
        extras = {"anchor_s": t1 - t0, **times, "cameras": F * NUM_JOINTS * A}
        return ReprContext(
            J, idx, anchors, normals, near_count=near_count, points=pts, hit=hit, surface=surface,
            hit_frac=hit_frac, weights=w, extras=extras,
        )  # fmt: skip

    def _check_ctx(self, ctx: ReprContext) -> None:
        if any(t is None for t in (ctx.points, ctx.surface, ctx.hit, ctx.hit_frac, ctx.weights)):
            raise GshoiError("this context has no J2GS surface points; build it with the j2gs representation")

    def encode(self, joints: Tensor, ctx: ReprContext) -> Tensor:
        """joints [F, 21, 3] → x [F, 21, A, 5] (module docstring)."""
        self._check_ctx(ctx)
        J = check_joints(joints)
        if J.shape[0] != ctx.frames:
            raise GshoiError(f"joints have {J.shape[0]} frames but the context has {ctx.frames}")
        Jb = J[:, :, None, :]  # [F, 21, 1, 3]
        r = Jb - ctx.surface.to(J)  # [F, 21, A, 3]
        R = torch.where(ctx.hit[..., None], Jb[:, :, :, None, :] - ctx.points.to(J), 0.0)
        D = R.norm(dim=-1).mean(-1, keepdim=True)  # [F, 21, A, 1]
        x = torch.cat([r / self.scale, D / self.scale, ctx.hit_frac.to(J)[..., None]], dim=-1)
        check_features(x, ctx, self.channels)
        return x

    def decode(self, x: Tensor, ctx: ReprContext) -> Tensor:
        """x [F, 21, A, 5] → joints [F, 21, 3] = weighted mean over anchors of (P̄ + offset)."""
        self._check_ctx(ctx)
        check_features(x, ctx, self.channels)
        J = ctx.surface.to(x) + self.scale * x[..., :3]  # [F, 21, A, 3]
        return (J * ctx.weights.to(x)[..., None]).sum(dim=2)

    def decode_refined(self, x: Tensor, ctx: ReprContext, gaussians, *, iterations: int = 1) -> Tensor:
        """Decode, rebuild the context at the decoded joints (same anchors), decode again; repeat."""
        J = self.decode(x, ctx)
        for _ in range(iterations):
            ctx = self.context(J, gaussians, anchor_idx=ctx.anchor_idx)
            J = self.decode(x, ctx)
        return J
