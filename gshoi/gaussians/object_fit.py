"""Object Gaussians fitted to a mesh, as a multi-view capture rig and a 2DGS trainer would.

Why: the denoiser needs object surfels that behave like real 2DGS output (centres scattered
around and inside the surface, soft opacities, imperfect silhouettes), not surfels snapped
onto mesh vertices. So we render the vertex-coloured mesh from outside-in cameras on a
sphere (unlit albedo, anti-aliased coverage as alpha, z-buffer depth), initialise surfels at
noisy surface samples and optimise them photometrically with the reference rasteriser.

Recipe (fixed budget): ``num_gaussians`` surfels throughout; every ``relocate_every``
iterations, surfels whose opacity fell below 0.005 are moved onto copies of live ones
(opacity-weighted draw, the pair's opacity split as 1 − √(1 − o), as in 3DGS-MCMC), which
keeps the count fixed and the budget in use. Losses: L1 RGB over a random background per
view, L1 alpha, and an L1 depth term (relative to the object radius) on fully covered pixels.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import trimesh
from torch import Tensor

from gshoi.errors import GshoiError
from gshoi.gaussians.core import Gaussians, quats_from_normals, rgb_to_sh
from gshoi.mesh import MeshSDF
from gshoi.render.camera import Cameras
from gshoi.render.preview import rasterize as zbuffer
from gshoi.render.reference import rasterize

__all__ = [
    "FitConfig",
    "fibonacci_sphere",
    "fit_object_gaussians",
    "mesh_corner_colors",
    "render_mesh_views",
    "rig",
]

log = logging.getLogger(__name__)


@dataclass
class FitConfig:
    """Optimisation settings beyond the public keyword arguments (defaults tuned for speed)."""

    fov_deg: float = 40.0
    heldout: int = 8
    batch_views: int = 2
    supersample: int = 2
    init_noise: float = 0.4  # centre noise σ, in units of the mean surfel spacing
    init_opacity: float = 0.5
    lr_means: float = 3e-4  # metres per step (decayed ×0.1 by the end)
    lr_quats: float = 5e-3
    lr_scales: float = 1.5e-2
    lr_opacity: float = 5e-2
    lr_colors: float = 5e-2
    alpha_weight: float = 1.0
    depth_weight: float = 2.0
    distortion_weight: float = 0.0  # 2DGS's depth distortion, per pixel, in units of the object radius²
    opacity_weight: float = 0.0  # binary entropy of the opacities: surfels either opaque or gone
    relocate_every: int = 50


def fibonacci_sphere(n: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """n near-uniform unit directions [n, 3] (Fibonacci lattice), randomly rotated if rng is given."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    d = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    if rng is not None:
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        d = d @ (q * np.sign(np.diag(r))).T
    return d


def rig(center: np.ndarray, radius: float, dirs: np.ndarray, *, fov_deg: float, size: int) -> Cameras:
    """Outside-in cameras at ``center + dist · dirs`` [C, 3] framing a sphere of ``radius``."""
    dist = radius / math.sin(math.radians(fov_deg) / 2.0) * 1.05
    eye = torch.as_tensor(center[None] + dist * dirs, dtype=torch.float32)
    target = torch.as_tensor(center, dtype=torch.float32).expand_as(eye)
    near, far = max(dist - 2.0 * radius, 1e-3), dist + 2.0 * radius
    return Cameras.look_at(eye, target, fov_deg=fov_deg, width=size, height=size, near=near, far=far)


def mesh_corner_colors(mesh: trimesh.Trimesh) -> np.ndarray:
    """Per-face-corner RGB [F, 3, 3] in 0..1 from vertex colours, face colours or a texture."""
    vis = mesh.visual
    F = len(mesh.faces)
    try:
        if getattr(vis, "kind", None) == "texture":
            vis = vis.to_color()
        kind = getattr(vis, "kind", None)
        if kind == "vertex":
            return np.asarray(vis.vertex_colors, dtype=np.float64)[:, :3][mesh.faces] / 255.0
        if kind == "face":
            fc = np.asarray(vis.face_colors, dtype=np.float64)[:, :3] / 255.0
            return np.repeat(fc[:, None], 3, axis=1)
    except Exception as exc:  # trimesh raises various errors for broken materials
        log.warning("could not read mesh colours (%s); using grey", exc)
    return np.full((F, 3, 3), 0.7)


def render_mesh_views(mesh: trimesh.Trimesh, cams: Cameras, supersample: int = 2) -> dict[str, Tensor]:
    """Ground-truth views of a coloured mesh: unlit albedo, coverage alpha and depth.

    Renders each camera at ``supersample``× resolution with the z-buffer of
    :mod:`gshoi.render.preview`, interpolates corner colours barycentrically at the hit
    points and box-filters down. Returns ``rgb`` [C, H, W, 3] premultiplied by coverage,
    ``alpha`` [C, H, W] (covered fraction) and ``depth`` [C, H, W] (mean camera z of the
    covered sub-samples, 0 where uncovered).
    """
    V = np.asarray(mesh.vertices, dtype=np.float64)
    Fc = np.asarray(mesh.faces, dtype=np.int64)
    corner = mesh_corner_colors(mesh)
    s = int(supersample)
    W, H = cams.width * s, cams.height * s
    out = {k: [] for k in ("rgb", "alpha", "depth")}
    for c in range(len(cams)):
        vm = cams.viewmats[c].double().numpy()
        K = cams.Ks[c].double().numpy().copy()
        K[:2] *= s
        vc = V @ vm[:3, :3].T + vm[:3, 3]
        fid, _ = zbuffer(vc, Fc, K, W, H)
        hit = fid >= 0
        jj, ii = np.nonzero(hit)
        d = np.stack([(ii + 0.5 - K[0, 2]) / K[0, 0], (jj + 0.5 - K[1, 2]) / K[1, 1], np.ones(len(ii))], 1)
        tri = vc[Fc[fid[hit]]]  # [M, 3, 3]
        # Möller–Trumbore: d·t = v0 + b1 (v1 − v0) + b2 (v2 − v0).
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        pv = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, pv)
        det = np.where(np.abs(det) < 1e-18, 1e-18, det)
        tv = -tri[:, 0]
        b1 = np.einsum("ij,ij->i", tv, pv) / det
        qv = np.cross(tv, e1)
        b2 = np.einsum("ij,ij->i", d, qv) / det
        t = np.einsum("ij,ij->i", e2, qv) / det  # camera z (d has z = 1)
        b = np.clip(np.stack([1 - b1 - b2, b1, b2], 1), 0.0, 1.0)
        b /= b.sum(1, keepdims=True)
        rgb = np.zeros((H, W, 3))
        rgb[hit] = np.einsum("mk,mkc->mc", b, corner[fid[hit]])
        depth = np.zeros((H, W))
        depth[hit] = t
        cov = hit.astype(np.float64)
        pool = lambda x: x.reshape(H // s, s, W // s, s, *x.shape[2:]).mean((1, 3))  # noqa: E731
        a = pool(cov)
        out["rgb"].append(pool(rgb))
        out["alpha"].append(a)
        out["depth"].append(np.where(a > 0, pool(depth) / np.maximum(a, 1e-12), 0.0))
    return {k: torch.as_tensor(np.stack(v), dtype=torch.float32) for k, v in out.items()}


def _psnr(a: Tensor, b: Tensor) -> float:
    mse = float(((a - b) ** 2).mean())
    return 10.0 * math.log10(1.0 / max(mse, 1e-12))


def _evaluate(params: dict[str, Tensor], cams: Cameras, gt: dict[str, Tensor]) -> dict[str, float]:
    """Held-out PSNR (over white), alpha MAE and depth errors (mm, where both alpha > 0.5)."""
    with torch.no_grad():
        out = rasterize(*_activated(params), cams, background=torch.ones(3))
    gt_rgb = gt["rgb"] + (1.0 - gt["alpha"][..., None])
    both = (out.alpha > 0.5) & (gt["alpha"] > 0.5)
    err = (out.depth_expected - gt["depth"])[both].abs() * 1e3
    err_med = (out.depth_median - gt["depth"])[both & (out.depth_median > 0)].abs() * 1e3
    nan = float("nan")
    return {
        "psnr_db": _psnr(out.rgb.clamp(0, 1), gt_rgb),
        "alpha_mae": float((out.alpha - gt["alpha"]).abs().mean()),
        "depth_err_mm_median": float(err.median()) if err.numel() else nan,
        "depth_err_mm_mean": float(err.mean()) if err.numel() else nan,
        "median_depth_err_mm_median": float(err_med.median()) if err_med.numel() else nan,
        "coverage_iou": float(both.sum() / ((out.alpha > 0.5) | (gt["alpha"] > 0.5)).sum().clamp_min(1)),
    }


def _activated(p: dict[str, Tensor]) -> tuple[Tensor, ...]:
    return (
        p["means"],
        p["quats"],
        torch.exp(p["log_scales"]),
        torch.sigmoid(p["opacity_logits"]),
        torch.sigmoid(p["color_logits"]),
    )


def _init_params(
    mesh: trimesh.Trimesh, n: int, cfg: FitConfig, rng: np.random.Generator
) -> dict[str, Tensor]:
    """Surfels at noisy surface samples: centres jittered in 3D, normals perturbed, grey."""
    pts, fidx = trimesh.sample.sample_surface(mesh, n, seed=int(rng.integers(2**31)))
    spacing = math.sqrt(mesh.area / n)
    nrm = np.asarray(mesh.face_normals)[fidx] + 0.25 * rng.normal(size=(n, 3))
    means = pts + cfg.init_noise * spacing * rng.normal(size=(n, 3))
    quats = quats_from_normals(torch.as_tensor(nrm, dtype=torch.float32))
    t = lambda x: torch.as_tensor(x, dtype=torch.float32)  # noqa: E731
    logit = math.log(cfg.init_opacity / (1 - cfg.init_opacity))
    return {
        "means": t(means),
        "quats": quats,
        "log_scales": torch.full((n, 2), math.log(0.7 * spacing)),
        "opacity_logits": torch.full((n,), logit),
        "color_logits": torch.zeros(n, 3),
    }


@torch.no_grad()
def _relocate(params: dict[str, Tensor], opt: torch.optim.Adam, gen: torch.Generator) -> int:
    """Move dead surfels (opacity < 0.005) onto jittered copies of live ones; returns how many."""
    o = torch.sigmoid(params["opacity_logits"])
    dead = torch.nonzero(o < 0.005).squeeze(1)
    live = torch.nonzero(o >= 0.005).squeeze(1)
    if len(dead) == 0 or len(live) == 0:
        return 0
    src = live[torch.multinomial(o[live], len(dead), replacement=True, generator=gen)]
    split = 1.0 - torch.sqrt(1.0 - o[src].clamp(max=0.99))
    for key in ("quats", "log_scales", "color_logits"):
        params[key][dead] = params[key][src]
    jitter = torch.randn(len(src), 3, generator=gen) * torch.exp(params["log_scales"][src]).mean(
        1, keepdim=True
    )
    params["means"][dead] = params["means"][src] + 0.5 * jitter
    logit = torch.log(split) - torch.log1p(-split)
    params["opacity_logits"][src] = logit
    params["opacity_logits"][dead] = logit
    for p in opt.param_groups:
        st = opt.state.get(p["params"][0])
        if st:
            for k in ("exp_avg", "exp_avg_sq"):
                st[k][dead] = 0.0
                st[k][src] = 0.0
    return len(dead)


def fit_object_gaussians(
    mesh: trimesh.Trimesh,
    *,
    num_gaussians: int = 5000,
    views: int = 48,
    iters: int = 300,
    image_size: int = 96,
    seed: int = 0,
    progress: bool = True,
    config: FitConfig | None = None,
    threads: int | None = 1,
) -> tuple[Gaussians, dict[str, Any]]:
    """Fit ``num_gaussians`` surfels to multi-view renders of a (vertex-coloured) mesh.

    Cameras: ``views`` training and ``config.heldout`` held-out outside-in views on a sphere
    (two differently rotated Fibonacci lattices), ``image_size`` px square. Returns the
    Gaussians (SH degree 0) and stats: count, centre signed distance to the mesh (mm,
    negative inside) mean/p5/p50/p95, held-out PSNR / alpha MAE / depth error before and
    after optimisation, and time_s. ``threads`` sets torch's intra-op threads for the call
    (restored after; None keeps torch's setting). The default is 1: measured on a shared
    2-core box, 2 threads were 1.6× faster when the other core was idle but ~10× slower
    when another job held it (threads wait at every op), while 1 thread is stable.
    """
    old_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(max(1, int(threads)))
    try:
        return _fit(mesh, num_gaussians, views, iters, image_size, seed, progress, config or FitConfig())
    finally:
        torch.set_num_threads(old_threads)


def _fit(
    mesh: trimesh.Trimesh,
    num_gaussians: int,
    views: int,
    iters: int,
    image_size: int,
    seed: int,
    progress: bool,
    cfg: FitConfig,
) -> tuple[Gaussians, dict[str, Any]]:
    from tqdm import tqdm

    t0 = time.perf_counter()
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise GshoiError("fit_object_gaussians needs a non-empty trimesh.Trimesh")
    if num_gaussians < 1 or views < 1 or iters < 0 or image_size < 4:
        raise GshoiError(
            f"fit_object_gaussians: need num_gaussians ≥ 1, views ≥ 1, iters ≥ 0, image_size ≥ 4 "
            f"(got {num_gaussians}, {views}, {iters}, {image_size})"
        )
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    center = 0.5 * (V.min(0) + V.max(0))
    radius = float(np.linalg.norm(V - center, axis=1).max())
    train = rig(center, radius, fibonacci_sphere(views, rng), fov_deg=cfg.fov_deg, size=image_size)
    test = rig(center, radius, fibonacci_sphere(cfg.heldout, rng), fov_deg=cfg.fov_deg, size=image_size)
    gt = render_mesh_views(mesh, train, cfg.supersample)
    gt_test = render_mesh_views(mesh, test, cfg.supersample)
    t_gt = time.perf_counter() - t0

    params = {k: v.requires_grad_(True) for k, v in _init_params(mesh, num_gaussians, cfg, rng).items()}
    before = _evaluate(params, test, gt_test)
    opt = torch.optim.Adam(
        [
            {"params": [params["means"]], "lr": cfg.lr_means},
            {"params": [params["quats"]], "lr": cfg.lr_quats},
            {"params": [params["log_scales"]], "lr": cfg.lr_scales},
            {"params": [params["opacity_logits"]], "lr": cfg.lr_opacity},
            {"params": [params["color_logits"]], "lr": cfg.lr_colors},
        ],
        eps=1e-15,
    )
    decay = 0.1 ** (1.0 / max(1, iters))
    relocated = 0
    bar = tqdm(range(iters), desc="object fit", disable=not progress, leave=False)
    for it in bar:
        idx = torch.randperm(views, generator=gen)[: cfg.batch_views]
        bg = torch.rand(3, generator=gen)
        act = _activated(params)
        out = rasterize(*act, train[idx], background=bg)
        a_gt = gt["alpha"][idx]
        target = gt["rgb"][idx] + (1.0 - a_gt[..., None]) * bg
        loss = (out.rgb - target).abs().mean() + cfg.alpha_weight * (out.alpha - a_gt).abs().mean()
        if cfg.depth_weight > 0:
            full = (a_gt > 0.999) & (out.alpha > 0.5)
            if bool(full.any()):
                dz = (out.depth_expected - gt["depth"][idx])[full].abs().mean() / radius
                loss = loss + cfg.depth_weight * dz
        if cfg.distortion_weight > 0:
            loss = loss + cfg.distortion_weight * out.distortion.mean() / radius**2
        if cfg.opacity_weight > 0:
            o = act[3].clamp(1e-6, 1 - 1e-6)
            loss = loss - cfg.opacity_weight * (o * o.log() + (1 - o) * (1 - o).log()).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        opt.param_groups[0]["lr"] *= decay
        if cfg.relocate_every and (it + 1) % cfg.relocate_every == 0 and it + 1 < 0.9 * iters:
            relocated += _relocate(params, opt, gen)
        if progress and it % 10 == 0:
            bar.set_postfix(loss=f"{float(loss):.4f}")
    after = _evaluate(params, test, gt_test)

    means, quats, scales, opac, rgb = (t.detach() for t in _activated(params))
    quats = quats / quats.norm(dim=-1, keepdim=True)
    opac = opac.clamp(1e-6, 1 - 1e-6)
    g = Gaussians(means, quats, scales, opac, rgb_to_sh(rgb.clamp(1e-4, 1 - 1e-4))[:, None, :]).validate(
        what="fitted object Gaussians"
    )
    sd = MeshSDF(V, mesh.faces).distance(means.double().numpy())  # negative inside
    sd_mm = sd * 1e3
    stats = {
        "count": g.num,
        "centre_sdf_mm": {
            "mean": float(sd_mm.mean()),
            "p5": float(np.percentile(sd_mm, 5)),
            "p50": float(np.percentile(sd_mm, 50)),
            "p95": float(np.percentile(sd_mm, 95)),
            "abs_mean": float(np.abs(sd_mm).mean()),
            "inside_fraction": float((sd < 0).mean()),
        },
        "heldout": {**after, "views": len(test)},
        "heldout_init": before,
        "depth_err_mm_median": after["depth_err_mm_median"],
        "depth_err_mm_mean": after["depth_err_mm_mean"],
        "psnr_db": after["psnr_db"],
        "opacity_mean": float(opac.mean()),
        "relocated": relocated,
        "settings": {
            "views": views,
            "iters": iters,
            "image_size": image_size,
            "batch_views": cfg.batch_views,
            "seed": seed,
            "threads": torch.get_num_threads(),
            "budget": "fixed (dead surfels relocated)",
        },
        "time_gt_s": t_gt,
        "time_s": time.perf_counter() - t0,
    }
    return g, stats


def preview_image(
    mesh,
    gaussians,
    *,
    size: int = 320,
    azimuth_deg: float = 35.0,
    elevation_deg: float = 25.0,
    background: tuple[float, float, float] = (0.55, 0.6, 0.68),
):
    """[H, 4W, 3] uint8: shaded mesh, mesh albedo, fitted Gaussians and their normals, one view.

    The mesh goes through :func:`gshoi.render.preview.render_mesh`; the Gaussians through the
    reference rasteriser with the same camera (extrinsics and intrinsics of
    :func:`gshoi.render.preview.camera`).
    """
    from gshoi.render.preview import camera, grid, render_mesh
    from gshoi.render.reference import rasterize_gaussians

    V = np.asarray(mesh.vertices, dtype=np.float64)
    centre = 0.5 * (V.min(0) + V.max(0))
    radius = float(np.linalg.norm(V - centre, axis=1).max())
    fov = 40.0
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    eye = centre + radius / math.sin(math.radians(fov) / 2) * 1.1 * np.array(
        [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
    )
    corner = None
    try:
        corner = np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
    except Exception:  # meshes without vertex colours render in the default tone
        pass
    shaded = render_mesh(
        mesh.vertices,
        mesh.faces,
        eye=eye,
        target=centre,
        fov_deg=fov,
        width=size,
        height=size,
        colors=corner,
        background=background,
    )
    R, t, K = camera(eye, centre, (0, 0, 1), fov, size, size)
    vm = np.eye(4)
    vm[:3, :3], vm[:3, 3] = R, t
    cams = Cameras(
        torch.tensor(vm, dtype=torch.float32), torch.tensor(K, dtype=torch.float32), size, size, 1e-3, 10.0
    )
    gt = render_mesh_views(mesh, cams, supersample=2)
    bg = torch.tensor(background, dtype=torch.float32)
    albedo = gt["rgb"][0] + (1.0 - gt["alpha"][0, ..., None]) * bg
    g = gaussians.to(dtype=torch.float32)
    out = rasterize_gaussians(g, cams, background=bg)
    nrm = out.normals[0] / out.alpha[0, ..., None].clamp_min(1e-6)
    light = torch.nn.functional.normalize(
        torch.tensor(centre - eye, dtype=torch.float32) - 0.35 * cams.viewmats[0, 1, :3], dim=0
    )
    shade = (0.35 + 0.65 * (nrm @ -light).abs())[..., None] * torch.tensor([0.9, 0.9, 0.9])
    shade = shade * out.alpha[0, ..., None] + (1.0 - out.alpha[0, ..., None]) * bg
    to8 = lambda x: np.round(np.clip(x.detach().cpu().numpy(), 0, 1) * 255).astype(np.uint8)  # noqa: E731
    shade_rgb = to8(shade)
    panels = [shaded, to8(albedo), to8(out.rgb[0]), shade_rgb]
    captions = [
        "mesh (shaded)",
        "mesh albedo (target)",
        f"2DGS fit ({g.num} surfels)",
        "2DGS normals (shaded)",
    ]
    return grid(panels, cols=4, captions=captions)
