"""Image metrics: PSNR, SSIM and the fixed-view renders they compare (hand + object Gaussians).

SSIM follows scikit-image's ``structural_similarity(..., gaussian_weights=True, sigma=1.5,
use_sample_covariance=False, data_range=1, channel_axis=-1)``: an 11-tap Gaussian window
(σ = 1.5, truncated at 3.5 σ), K1 = 0.01, K2 = 0.03, the SSIM map averaged over the pixels
at least 5 px from the border and over channels. LPIPS needs pretrained network weights that
cannot be fetched offline, so it is not computed.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gshoi.errors import ShapeError

__all__ = ["psnr", "render_views", "sequence_cameras", "ssim"]

_SIGMA, _TRUNCATE = 1.5, 3.5
_RADIUS = int(_TRUNCATE * _SIGMA + 0.5)  # 5 → 11 taps


def psnr(img: np.ndarray, ref: np.ndarray, *, data_range: float = 1.0, cap_db: float = 100.0) -> float:
    """Peak signal-to-noise ratio (dB) of img against ref (same shape); identical → ``cap_db``."""
    a, b = np.asarray(img, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    if a.shape != b.shape:
        raise ShapeError(f"psnr needs images of one shape, got {a.shape} and {b.shape}")
    mse = float(np.mean((a - b) ** 2))
    if mse <= 0:
        return float(cap_db)
    return float(min(cap_db, 10.0 * math.log10(data_range**2 / mse)))


def _window() -> torch.Tensor:
    x = torch.arange(-_RADIUS, _RADIUS + 1, dtype=torch.float64)
    w = torch.exp(-0.5 * (x / _SIGMA) ** 2)
    return w / w.sum()


def ssim(img: np.ndarray, ref: np.ndarray, *, data_range: float = 1.0) -> float:
    """Mean SSIM of img against ref: [H, W] or [H, W, C] (channels averaged); see module doc."""
    a = torch.as_tensor(np.asarray(img, dtype=np.float64))
    b = torch.as_tensor(np.asarray(ref, dtype=np.float64))
    if a.shape != b.shape or a.dim() not in (2, 3):
        raise ShapeError(f"ssim needs two [H, W] or [H, W, C] images of one shape, got {a.shape}, {b.shape}")
    if a.dim() == 2:
        a, b = a[..., None], b[..., None]
    H, W, _ = a.shape
    if min(H, W) < 2 * _RADIUS + 1:
        raise ShapeError(f"ssim needs images of at least {2 * _RADIUS + 1} px a side, got {H}×{W}")
    x = torch.stack([a, b, a * a, b * b, a * b]).permute(0, 3, 1, 2).reshape(-1, 1, H, W)  # [5C, 1, H, W]
    w = _window()
    # Valid separable filtering: only pixels whose window lies inside the image, which are
    # exactly those skimage keeps after cropping its (padding-dependent) border.
    x = torch.nn.functional.conv2d(x, w.view(1, 1, -1, 1))
    x = torch.nn.functional.conv2d(x, w.view(1, 1, 1, -1))
    ux, uy, uxx, uyy, uxy = x.reshape(5, -1, *x.shape[-2:])
    vx, vy, vxy = uxx - ux * ux, uyy - uy * uy, uxy - ux * uy
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    s = ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))
    return float(s.mean())


def sequence_cameras(mesh, hand_points: np.ndarray, cfg):
    """``cfg.views`` fixed cameras around an object that frame it and the GT hand.

    mesh: the object (trimesh); hand_points: [K, N, 3] GT hand Gaussian centres of the
    rendered frames. Centre = the object's bounding-box centre; radius = the farthest object
    vertex or hand point; eyes on a circle at ``cfg.elevation_deg``, azimuths 45° + 360°·i/V.
    """
    from gshoi.render.camera import Cameras

    centre = np.asarray(mesh.bounds, dtype=np.float64).mean(0)
    pts = np.concatenate([np.asarray(mesh.vertices, np.float64), np.asarray(hand_points).reshape(-1, 3)])
    r = float(np.linalg.norm(pts - centre, axis=1).max())
    d = 1.05 * r / math.sin(math.radians(cfg.fov_deg) / 2)
    el = math.radians(cfg.elevation_deg)
    az = np.radians(45.0 + 360.0 * np.arange(cfg.views) / cfg.views)
    dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.full_like(az, np.sin(el))], 1)
    eye = torch.as_tensor(centre + d * dirs, dtype=torch.float32)
    target = torch.as_tensor(centre, dtype=torch.float32)
    return Cameras.look_at(
        eye,
        target,
        fov_deg=cfg.fov_deg,
        width=cfg.size,
        height=cfg.size,
        near=max(1e-3, d - 1.5 * r),
        far=d + 1.5 * r,
    )


def render_views(track, frames: list[int], gaussians, hand_gaussians, cameras, cfg) -> np.ndarray:
    """RGB renders [K, V, H, W, 3] of object + posed hand Gaussians at the track's frames."""
    from gshoi.gaussians.core import Gaussians
    from gshoi.render.reference import rasterize_gaussians

    bg = torch.tensor(cfg.background, dtype=torch.float32)
    pose = track.pose[frames].float()
    trans = torch.from_numpy(track.trans[frames]).float()
    shape = torch.from_numpy(track.shape).float().expand(len(frames), -1)
    out = []
    with torch.no_grad():
        hands = hand_gaussians.posed(pose, trans, shape)
        obj = gaussians.to(dtype=torch.float32)
        for k in range(len(frames)):
            g = Gaussians.cat([obj, hands[k]])
            out.append(rasterize_gaussians(g, cameras, background=bg).rgb.clamp(0, 1).numpy())
    return np.stack(out)
