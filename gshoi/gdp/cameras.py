"""Bone cameras and the penetration depth of finger bones (paper Algorithm 2, PeneDepth),
and :class:`FingerChain`, the forward kinematics of one finger at new flexion angles.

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

__all__ = [
    "BONE_KEYPOINTS",
    "FINGER_KEYPOINT_IDS",
    "CameraSettings",
    "FingerChain",
    "bone_cameras",
    "bone_pene_depth",
    "chain_pene_depth",
]

#: [5, 3, 2] (proximal, distal) keypoint indices (MediaPipe order) of each finger's three bones.
BONE_KEYPOINTS: np.ndarray = np.array(
    [[(FINGER_KEYPOINTS[f][i], FINGER_KEYPOINTS[f][i + 1]) for i in range(3)] for f in FINGERS],
    dtype=np.int64,
)
#: [5, 3] MANO joint indices (root, middle, tip joint) of each finger; joint j rotates bones ≥ its own.
FINGER_JOINT_IDS: np.ndarray = np.array([FINGER_JOINTS[f] for f in FINGERS], dtype=np.int64)
#: [5, 4] keypoint indices (MediaPipe order) of each finger, base to tip; bone b runs b → b + 1.
FINGER_KEYPOINT_IDS: np.ndarray = np.array([FINGER_KEYPOINTS[f] for f in FINGERS], dtype=np.int64)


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
    idx = torch.as_tensor(FINGER_KEYPOINT_IDS, device=keypoints.device)[fingers]  # [M, 4]
    rows = torch.arange(keypoints.shape[0], device=keypoints.device)[:, None]
    return chain_pene_depth(keypoints[rows, idx], bones, gaussians, cam)


def chain_pene_depth(
    chain: Tensor,  # [M, 4, 3] one finger's keypoints per row, base to tip
    bones: tuple[int, ...],  # which bones to render: subset of (0 root, 1 middle, 2 tip)
    gaussians,
    cam: CameraSettings,
) -> Tensor:
    """Penetration depth (m) of the chosen bones of each finger → [M, len(bones)], one render call."""
    from gshoi.render.fast_depth import render_depth

    M, nb = chain.shape[0], len(bones)
    if M == 0 or nb == 0:
        return chain.new_zeros(M, nb)
    b = list(bones)
    prox = chain[:, b].reshape(-1, 3)
    dist = chain[:, [i + 1 for i in b]].reshape(-1, 3)
    cams = bone_cameras(prox, dist, cam)
    out = render_depth(gaussians.means, gaussians.quats, gaussians.scales, gaussians.opacities, cams)
    # Eq. 8 with R = J − P: the camera centre is J, so |R| = depth · |K⁻¹(u, v, 1)| per pixel
    # (the same for every bone camera) and 0 where nothing renders (depth 0), as in j2gs_vectors.
    ray = cams[0].camera_rays()[0].norm(dim=-1)  # [H, W]
    d = (out.depth_expected.to(dist.dtype) * ray).mean((-1, -2))  # [M·nb]
    return d.reshape(M, nb)


def _mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[..., 3, 3] @ [..., 3, 3] written elementwise, so a row's bits never depend on the batch."""
    return a[..., :, 0:1] * b[..., 0:1, :] + a[..., :, 1:2] * b[..., 1:2, :] + a[..., :, 2:3] * b[..., 2:3, :]


def _mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """[..., 3, 3] @ [..., 3] written elementwise."""
    return a[..., :, 0] * v[..., 0:1] + a[..., :, 1] * v[..., 1:2] + a[..., :, 2] * v[..., 2:3]


def _times_rz(a: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """a [..., 3, 3] @ Rz(θ) with c = cos θ, s = sin θ [...]."""
    out = a.copy()
    c, s = c[..., None], s[..., None]
    out[..., :, 0] = a[..., :, 0] * c + a[..., :, 1] * s
    out[..., :, 1] = a[..., :, 1] * c - a[..., :, 0] * s
    return out


class FingerChain:
    """Forward kinematics of one finger at new flexion angles, all else fixed (float64 numpy).

    A finger's joint j has world rotation Q_j = Q_{j-1} · X_j · Rx(twist) Ry(abduction) Rz(z)
    (Q_{-1} X_0 is the wrist's frame times the fixed rest offset) and the next keypoint is
    Q_j · o_j further on. ``G`` = X_j · Rx Ry and the offsets ``o`` are read off one full
    forward pass per frame, so a candidate costs a few elementwise products instead of a full
    hand. :meth:`build` checks the chain against ``hand.forward`` at the input and at the flat
    pose and returns None where the model is not such a chain. Sines and cosines come from a
    table of the grid angles k·δz, so every candidate's keypoints are bit-identical however
    the candidates are batched (the faithful and the batched walk see the same numbers).
    """

    def __init__(self, G: np.ndarray, base: np.ndarray, off: np.ndarray, delta_z: float, kmax: int) -> None:
        self.G = G  # [F, 5, 3, 3, 3] per joint X_j · Rx Ry
        self.base = base  # [F, 5, 3] the finger's base keypoint (its root joint)
        self.off = off  # [F, 5, 3, 3] next keypoint in joint j's frame
        grid = np.arange(kmax + 1, dtype=np.float64) * delta_z
        self.cos, self.sin = np.cos(grid), np.sin(grid)

    def _eval(self, frames: np.ndarray, fingers: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
        G, off = self.G[frames, fingers], self.off[frames, fingers]  # [M, 3, 3, 3], [M, 3, 3]
        pts = [self.base[frames, fingers]]
        Q = None
        for j in range(3):
            Q = _times_rz(G[:, j] if Q is None else _mm(Q, G[:, j]), c[:, j], s[:, j])
            pts.append(pts[-1] + _mv(Q, off[:, j]))
        return np.stack(pts, 1)

    def keypoints(self, frames: np.ndarray, fingers: np.ndarray, ks: np.ndarray) -> np.ndarray:
        """frames, fingers [M], flexion steps ks [M, 3] → the finger's keypoints [M, 4, 3]."""
        return self._eval(frames, fingers, self.cos[ks], self.sin[ks])

    @classmethod
    def build(
        cls,
        hand,
        pose: Tensor,  # [F, 16, 3] float64
        trans: Tensor,  # [F, 3]
        shape: Tensor | None,  # [F, S]
        euler: Tensor,  # [F, 15, 3] hand.pose_to_euler(pose)
        delta_z: float,
        kmax: int,
        tol: float = 1e-9,
    ) -> FingerChain | None:
        from gshoi.hand.base import euler_to_local

        out = hand.forward(pose, trans, shape)
        Q = out.frames[..., :3, :3].double().cpu().numpy()  # [F, 16, 3, 3]
        kp = out.keypoints.double().cpu().numpy()  # [F, 21, 3]
        J, K = FINGER_JOINT_IDS, FINGER_KEYPOINT_IDS
        flat_eul = euler.clone()
        flat_eul[..., 2] = 0.0
        R = euler_to_local(euler).double().cpu().numpy()[:, J - 1]  # [F, 5, 3, 3, 3]
        Rxy = euler_to_local(flat_eul).double().cpu().numpy()[:, J - 1]
        # The hand's constant rotations need not be exactly orthonormal in float64 (float32
        # assets): use true inverses so the chain reproduces forward() to rounding.
        Qj, Qinv = Q[:, J], np.linalg.inv(Q[:, J])  # [F, 5, 3 joints, 3, 3]
        Rt = np.swapaxes(R, -1, -2)  # R is a float64 Euler matrix: orthonormal
        G = np.empty_like(Qj)
        G[:, :, 0] = _mm(_mm(Qj[:, :, 0], Rt[:, :, 0]), Rxy[:, :, 0])
        for j in (1, 2):
            G[:, :, j] = _mm(_mm(_mm(Qinv[:, :, j - 1], Qj[:, :, j]), Rt[:, :, j]), Rxy[:, :, j])
        off = _mv(Qinv, kp[:, K[:, 1:]] - kp[:, K[:, :-1]])  # [F, 5, 3, 3]
        chain = cls(G, kp[:, K[:, 0]], off, delta_z, kmax)
        # Check against full forward kinematics at the input and with every finger flat.
        F = pose.shape[0]
        fr, fi = np.repeat(np.arange(F), 5), np.tile(np.arange(5), F)
        z = euler.double().cpu().numpy()[:, J - 1, 2].reshape(F * 5, 3)
        ok = np.abs(chain._eval(fr, fi, np.cos(z), np.sin(z)) - kp[:, K].reshape(F * 5, 4, 3)).max() <= tol
        flat = hand.forward(hand.euler_to_pose(flat_eul, pose[:, 0]), trans, shape).keypoints
        ones, zeros = np.ones((F * 5, 3)), np.zeros((F * 5, 3))
        err = np.abs(
            chain._eval(fr, fi, ones, zeros) - flat.double().cpu().numpy()[:, K].reshape(F * 5, 4, 3)
        )
        return chain if ok and bool(np.isfinite(G).all()) and err.max() <= tol else None
