"""Bone cameras and the penetration depth of finger bones (paper Algorithm 2, PeneDepth).

Each finger has three bones: root (base joint → second joint), middle and tip (last joint →
fingertip); for the thumb the base is the CMC. A bone camera sits at the bone's *distal*
end and looks back along the bone at its proximal end (look-at of Eq. 6), with the far
plane at the bone's length. The object Gaussians are splatted into it as a depth map and
the J2GS distance (Eq. 8) of the camera centre to what renders is the bone's penetration
depth; pixels where nothing renders contribute 0.

What this detects: the depth map is non-empty exactly when some object surfel lies within
the bone length in front of the camera, i.e. the bone crosses the object's surface, or its
distal end is inside the object and the surface lies between the two joints. A bone wholly
inside an object with no Gaussians along it renders nothing and is not detected (a
limitation of the paper's design; trained 2DGS has interior surfels that usually reveal it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gshoi.hand.topology import FINGER_JOINTS, FINGER_KEYPOINTS, FINGERS

__all__ = ["BONE_KEYPOINTS", "CameraSettings", "bone_cameras", "bone_pene_depth"]

#: [5, 3, 2] (proximal, distal) keypoint indices (MediaPipe order) of each finger's three bones.
BONE_KEYPOINTS: np.ndarray = np.array(
    [[(FINGER_KEYPOINTS[f][i], FINGER_KEYPOINTS[f][i + 1]) for i in range(3)] for f in FINGERS],
    dtype=np.int64,
)
#: [5, 3] MANO joint indices (root, middle, tip joint) of each finger; joint j rotates bones ≥ its own.
FINGER_JOINT_IDS: np.ndarray = np.array([FINGER_JOINTS[f] for f in FINGERS], dtype=np.int64)


@dataclass(frozen=True)
class CameraSettings:
    """Image size (px), horizontal field of view (deg) and near plane (m) of the bone cameras."""

    size: int = 8
    fov_deg: float = 4.0
    near: float = 1e-4


def bone_cameras(proximal: Tensor, distal: Tensor, cam: CameraSettings):
    """Cameras at distal [C, 3] looking at proximal [C, 3], far plane = bone length → Cameras."""
    from gshoi.render.fast_depth import joint_cameras

    length = (proximal - distal).norm(dim=-1)  # [C]
    far = torch.clamp(length, min=cam.near * 2.0)
    return joint_cameras(distal, proximal, fov_deg=cam.fov_deg, size=cam.size, near=cam.near, far=far)


def bone_pene_depth(
    keypoints: Tensor,  # [M, 21, 3] posed keypoints (MediaPipe order)
    fingers: Tensor,  # [M] long finger index (0 thumb … 4 pinky)
    bones: tuple[int, ...],  # which bones to render: subset of (0 root, 1 middle, 2 tip)
    gaussians,
    cam: CameraSettings,
) -> Tensor:
    """Penetration depth (J2GS distance, m) of the chosen bones of each row → [M, len(bones)].

    All M × len(bones) cameras go to the renderer in one call.
    """
    from gshoi.render.fast_depth import render_depth

    M, nb = keypoints.shape[0], len(bones)
    if M == 0 or nb == 0:
        return keypoints.new_zeros(M, nb)
    idx = torch.as_tensor(BONE_KEYPOINTS, device=keypoints.device)[fingers][:, list(bones)]  # [M, nb, 2]
    rows = torch.arange(M, device=keypoints.device)[:, None].expand(M, nb)
    prox = keypoints[rows, idx[..., 0]].reshape(-1, 3)
    dist = keypoints[rows, idx[..., 1]].reshape(-1, 3)
    cams = bone_cameras(prox, dist, cam)
    out = render_depth(gaussians.means, gaussians.quats, gaussians.scales, gaussians.opacities, cams)
    # Eq. 8 with R = J − P: the camera centre is J, so |R| = depth · |K⁻¹(u, v, 1)| per pixel
    # (the same for every bone camera) and 0 where nothing renders (depth 0), as in j2gs_vectors.
    ray = cams[0].camera_rays()[0].norm(dim=-1)  # [H, W]
    d = (out.depth_expected.to(dist.dtype) * ray).mean((-1, -2))  # [M·nb]
    return d.reshape(M, nb)
