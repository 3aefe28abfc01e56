"""The paper's noise protocol (GeneOH's) and the PCA basis of the finger pose it draws on.

:class:`PaperNoise`: i.i.d. Gaussian noise per frame on the wrist translation (std 0.01 m) and
the global rotation (std 0.05 rad, an axis-angle perturbation composed with the rotation),
both in the world frame (:mod:`gshoi.data.noise_base`), and on the coefficients of a
24-component PCA basis of the finger pose (:class:`PosePCA`; std 0.4, calibrated by
:func:`gshoi.data.noise_calibrate.calibrate_pose_std` so the input MPJPE is 23 ± 2 mm).
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from gshoi.data.noise_base import Seed, _compose_rotation, _rebuild, _streams, object_pose, to_object_frame
from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, GshoiError, ShapeError
from gshoi.io import atomic_path, load_npz

log = logging.getLogger(__name__)

PCA_FORMAT_VERSION = 1
POSE_UNITS = ("raw", "whitened")
MIRROR_AA = np.array([-1.0, -1.0, 1.0])  # right ↔ left bone-local axis-angle (see OpenHand)


def _flat_pose(poses) -> np.ndarray:
    """[N, 15, 3] / [N, 45] / [N, 16, 3] (global first) → [N, 45] float64."""
    x = poses.detach().cpu().numpy() if isinstance(poses, torch.Tensor) else np.asarray(poses)
    x = x.astype(np.float64)
    if x.ndim == 3 and x.shape[1:] == (16, 3):
        x = x[:, 1:]
    if x.ndim == 3 and x.shape[1:] == (15, 3):
        x = x.reshape(len(x), 45)
    if x.ndim != 2 or x.shape[1] != 45:
        raise ShapeError(f"finger poses must be [N, 15, 3], [N, 16, 3] or [N, 45], got {x.shape}")
    return x


# -- PCA basis of the finger pose ----------------------------------------------------------------
@dataclass
class PosePCA:
    """PCA of the 45-D finger pose (15 bone-local axis-angle rotations, right hand).

    ``components`` rows are orthonormal, sorted by decreasing ``explained_variance``
    (rad²). Coefficients come in two units: *raw* (``c = (x − mean) · componentsᵀ``, rad
    along unit directions, as MANO's ``hands_components``) and *whitened* (raw divided by
    √variance, unit variance over the fitting poses).
    """

    mean: np.ndarray  # [45]
    components: np.ndarray  # [K, 45]
    explained_variance: np.ndarray  # [K]
    total_variance: float
    n_samples: int

    @classmethod
    def fit(cls, finger_poses, n_components: int = 24) -> PosePCA:
        """finger_poses: [N, 15, 3] or [N, 45] (or [N, 16, 3]) axis-angle → the PCA basis.

        SVD of the centred data in float64 (no covariance matrix is formed, so small
        variances keep their precision). Each component's sign is fixed so its largest
        entry is positive, which makes the basis reproducible.
        """
        X = _flat_pose(finger_poses)
        if not np.isfinite(X).all():
            raise GshoiError("PosePCA.fit: poses contain NaN or Inf")
        if not 1 <= n_components <= 45:
            raise GshoiError(f"PosePCA.fit: n_components must be in 1…45, got {n_components}")
        if len(X) <= n_components:
            raise GshoiError(f"PosePCA.fit needs more than {n_components} poses, got {len(X)}")
        mean = X.mean(0)
        _, S, Vt = np.linalg.svd(X - mean, full_matrices=False)
        var = S**2 / (len(X) - 1)
        comps = Vt[:n_components]
        signs = np.sign(comps[np.arange(n_components), np.abs(comps).argmax(1)])
        comps = comps * signs[:, None]
        if var[n_components - 1] < 1e-12 * max(var[0], 1e-300):
            log.warning(
                "PosePCA.fit: the poses span < %d dimensions; trailing components are arbitrary", n_components
            )
        return cls(mean, comps, var[:n_components].copy(), float(var.sum()), len(X))

    @property
    def n_components(self) -> int:
        return len(self.components)

    @property
    def explained_variance_ratio(self) -> np.ndarray:
        """[K] fraction of the total pose variance along each component."""
        return self.explained_variance / self.total_variance

    def _scale(self, whiten: bool) -> np.ndarray:
        return np.sqrt(np.maximum(self.explained_variance, 1e-12)) if whiten else np.ones(self.n_components)

    def project(self, finger_poses, whiten: bool = False) -> np.ndarray:
        """[N, 15, 3] / [N, 45] → coefficients [N, K] (raw, or whitened)."""
        return (_flat_pose(finger_poses) - self.mean) @ self.components.T / self._scale(whiten)

    def reconstruct(self, coeffs, whiten: bool = False) -> np.ndarray:
        """Coefficients [N, K] → finger poses [N, 15, 3]."""
        c = np.asarray(coeffs, dtype=np.float64)
        return (self.mean + (c * self._scale(whiten)) @ self.components).reshape(len(c), 15, 3)

    def noise_covariance(self, std: float, unit: str = "raw") -> np.ndarray:
        """[45, 45] covariance of the pose offset when each coefficient gets N(0, std²) noise."""
        s = self._scale(_check_unit(unit) == "whitened")
        return std**2 * (self.components.T * s**2) @ self.components

    def digest(self) -> str:
        """Short content hash, recorded in manifests next to the noise parameters."""
        h = hashlib.sha256()
        for a in (self.mean, self.components, self.explained_variance):
            h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
        return h.hexdigest()[:16]

    def save(self, path: str | Path) -> Path:
        """Write ``pca.npz`` atomically (:func:`gshoi.io.atomic_path`)."""
        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(
            fh, format_version=np.array(PCA_FORMAT_VERSION), mean=self.mean, components=self.components,
            explained_variance=self.explained_variance, total_variance=np.array(self.total_variance),
            n_samples=np.array(self.n_samples),
        )  # fmt: skip
        return path

    @classmethod
    def load(cls, path: str | Path) -> PosePCA:
        path = Path(path)
        d = load_npz(path, "pose PCA")
        need = ("mean", "components", "explained_variance", "total_variance", "n_samples")
        missing = [k for k in need if k not in d]
        if missing:
            raise FileFormatError(f"{path}: pose PCA lacks {missing}")
        if int(d.get("format_version", 1)) > PCA_FORMAT_VERSION:
            raise FileFormatError(
                f"{path}: pose PCA format {int(d['format_version'])} is newer than this gshoi"
            )
        K = len(d["components"])
        if (
            d["mean"].shape != (45,)
            or d["components"].shape != (K, 45)
            or d["explained_variance"].shape != (K,)
        ):
            raise FileFormatError(
                f"{path}: pose PCA arrays must be mean [45], components [K, 45], variance [K]"
            )
        return cls(
            d["mean"].astype(np.float64), d["components"].astype(np.float64),
            d["explained_variance"].astype(np.float64), float(d["total_variance"]), int(d["n_samples"]),
        )  # fmt: skip


def _check_unit(unit: str) -> str:
    if unit not in POSE_UNITS:
        raise GshoiError(f"pose noise unit must be one of {POSE_UNITS}, got {unit!r}")
    return unit


# -- the paper's protocol -----------------------------------------------------------------------
@dataclass
class PaperNoise:
    """GeneOH's noise protocol: i.i.d. per frame on translation, global rotation and pose PCA.

    ``pose_unit`` says what the 0.4 multiplies. ``"raw"`` (default) follows GeneOH
    literally: its 0.4 is added to MANO's 24 PCA coefficients, and MANO's
    ``hands_components`` rows are (nearly) unit vectors, not whitened, so the noise is
    0.4 rad along each of 24 unit directions and does not depend on how varied the
    fitting poses were. ``"whitened"`` multiplies by each component's own std instead
    (0.4 = 40 % of the natural spread along it), which ties the noise to the dataset
    that built the basis. Either way :func:`calibrate_pose_std` finds the std that gives
    the paper's input MPJPE for *this* hand and basis.
    """

    kind: ClassVar[str] = "paper"
    trans_std: float = 0.01  # m, per axis
    rot_std: float = 0.05  # rad, per axis of the axis-angle perturbation
    pose_std: float = 0.4  # per PCA coefficient, in pose_unit
    pose_unit: str = "raw"
    pca: PosePCA | None = field(default=None, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_unit(self.pose_unit)
        for k in ("trans_std", "rot_std", "pose_std"):
            if not getattr(self, k) >= 0:
                raise GshoiError(f"PaperNoise.{k} must be ≥ 0, got {getattr(self, k)}")

    def to_dict(self) -> dict:
        d = {"kind": self.kind, **{f.name: getattr(self, f.name) for f in fields(self) if f.name != "pca"}}
        d["n_components"] = self.pca.n_components if self.pca is not None else None
        d["pca_digest"] = self.pca.digest() if self.pca is not None else None
        return d

    def sample_pose_delta(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """[n, 45] right-hand finger-pose offsets: N(0, pose_std²) on each coefficient, mapped back."""
        if self.pose_std == 0:
            return np.zeros((n, 45))
        if self.pca is None:
            raise GshoiError("PaperNoise needs a PosePCA basis (PosePCA.fit(poses) or PosePCA.load(path))")
        z = rng.standard_normal((n, self.pca.n_components)) * self.pose_std
        return (z * self.pca._scale(self.pose_unit == "whitened")) @ self.pca.components


def _paper(track: PoseTrack, model: PaperNoise, seed: Seed, hand) -> PoseTrack:
    """Paper noise on one track: translation and rotation drawn in the world frame."""
    F = len(track)
    r_t, r_r, r_p = _streams(seed, 3)
    R, _ = object_pose(track)
    trans = track.trans + to_object_frame(r_t.normal(0.0, model.trans_std, (F, 3)), R)
    go = _compose_rotation(track.global_orient, to_object_frame(r_r.normal(0.0, model.rot_std, (F, 3)), R))
    delta = model.sample_pose_delta(F, r_p).reshape(F, 15, 3)
    if track.side == "left":
        delta = delta * MIRROR_AA
    fingers = track.finger_pose + delta
    return _rebuild(track, hand, go, fingers, trans, track.shape)
