"""Pictures of hand-object scenes: the posed hand Gaussians with an object's Gaussians.

:func:`render_track_frame` poses the hand's surfels at one frame of a pose track,
concatenates them with the object's surfels and renders RGB with the reference 2DGS
rasteriser from a camera orbiting the object centre (world z up: azimuth about +z,
elevation above the xy plane), at a distance that frames hand and object (``gshoi render``).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gshoi.errors import GshoiError
from gshoi.gaussians.core import Gaussians

__all__ = ["SceneView", "frame_camera", "parse_view", "render_scene", "render_track_frame", "scene_radius"]

log = logging.getLogger(__name__)


@dataclass
class SceneView:
    """Where the camera looks from: degrees, world z up."""

    azimuth_deg: float = 30.0
    elevation_deg: float = 20.0
    fov_deg: float = 40.0


def parse_view(text: str) -> SceneView:
    """``"azimuth,elevation"`` in degrees → :class:`SceneView`."""
    parts = [p.strip() for p in text.split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        az, el = float(parts[0]), float(parts[1])
    except ValueError as exc:
        raise GshoiError(f"--view must be 'azimuth,elevation' in degrees (e.g. 30,20), got {text!r}") from exc
    if not (math.isfinite(az) and math.isfinite(el)) or abs(el) > 90:
        raise GshoiError(f"--view elevation must be within [-90, 90] degrees, got {text!r}")
    return SceneView(az, el)


def scene_radius(centre: Tensor, obj: Tensor, hand: Tensor | None = None) -> float:
    """Radius about centre [3] that holds the hand points [P, 3] and the object points [Q, 3].

    The object's 99.5th percentile is used, so a few floaters in a trained file do not
    shrink the picture; every hand point counts.
    """
    r = torch.quantile((obj - centre).norm(dim=-1).double(), 0.995).item()
    if hand is not None and hand.numel():
        r = max(r, float((hand - centre).norm(dim=-1).max()))
    return max(r, 1e-3)


def frame_camera(centre: Tensor, radius: float, view: SceneView, size: int):
    """A :class:`~gshoi.render.camera.Cameras` looking at centre [3] from ``view``.

    The distance puts the sphere of ``radius`` about ``centre`` inside the field of view
    with a 5% margin.
    """
    from gshoi.render.camera import Cameras

    r = radius
    dist = 1.05 * r / math.sin(math.radians(view.fov_deg) / 2)
    az, el = math.radians(view.azimuth_deg), math.radians(view.elevation_deg)
    d = torch.tensor([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    eye = centre.double() + dist * d.double()
    return Cameras.look_at(
        eye.to(centre.dtype),
        centre,
        fov_deg=view.fov_deg,
        width=size,
        height=size,
        near=max(1e-3, 0.01 * dist),
        far=dist + 4 * r,
    )


def render_scene(
    gaussians: Gaussians, cameras, *, background=(1.0, 1.0, 1.0), view_dependent: bool = True
) -> np.ndarray:
    """Render unbatched Gaussians from one camera → [H, W, 3] float image in [0, 1].

    Colours use all SH bands seen from the camera when ``view_dependent``. The background
    is composited here as ``rgb + (1 − alpha) · background`` from a render on black.
    """
    from gshoi.render.reference import rasterize

    eye = cameras.centers[0].to(gaussians.means)
    colors = gaussians.colors_from(eye) if view_dependent else gaussians.colors
    with torch.no_grad():
        out = rasterize(
            gaussians.means, gaussians.quats, gaussians.scales, gaussians.opacities, colors, cameras
        )
    bg = torch.as_tensor(background, dtype=out.rgb.dtype)
    img = out.rgb[0] + (1.0 - out.alpha[0])[..., None] * bg
    return img.clamp(0.0, 1.0).cpu().numpy()


def render_track_frame(
    obj: Gaussians,
    track,
    frame: int,
    *,
    view: SceneView,
    size: int,
    model: str | None = None,
    hand_gaussians: int = 8000,
    seed: int = 0,
    background=(1.0, 1.0, 1.0),
) -> tuple[np.ndarray, dict]:
    """Frame ``frame`` of a :class:`~gshoi.data.track.PoseTrack` with object Gaussians ``obj``
    → (image [H, W, 3] in [0, 1], facts: frame, surfel counts, view, camera distance)."""
    from gshoi.gaussians.hand import HandGaussians
    from gshoi.hand import load_hand

    F = len(track)
    if not -F <= frame < F:
        raise GshoiError(f"frame {frame} is out of range: the track has {F} frames (0…{F - 1})")
    k = frame % F
    hand = load_hand(model or track.hand_model, track.side)
    if len(track.shape) != hand.shape_dim:
        raise GshoiError(
            f"the track's shape has {len(track.shape)} values but the {track.hand_model!r} hand needs "
            f"{hand.shape_dim}; pass --model for the track's hand model"
        )
    hg = HandGaussians(hand, num=hand_gaussians, seed=seed)
    with torch.no_grad():
        hand_g = hg.posed(track.pose[k], torch.from_numpy(track.trans[k]), torch.from_numpy(track.shape))
    scene = Gaussians.cat([obj, hand_g])
    centre = 0.5 * (obj.means.min(0).values + obj.means.max(0).values)
    cams = frame_camera(centre, scene_radius(centre, obj.means, hand_g.means), view, size)
    img = render_scene(scene, cams, background=background)
    info = {
        "frame": k,
        "object_gaussians": obj.num,
        "hand_gaussians": hand_g.num,
        "view": {"azimuth_deg": view.azimuth_deg, "elevation_deg": view.elevation_deg},
        "camera_distance_m": round(float((cams.centers[0] - centre).norm()), 4),
    }
    return img, info
