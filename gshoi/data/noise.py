"""Noise models for hand pose tracks: the paper's protocol and a tracker-like model.

* :class:`PaperNoise` — GeneOH's protocol, which the paper follows: i.i.d. Gaussian noise
  per frame on the translation (std 0.01 m), on the global rotation (std 0.05 rad, an
  axis-angle perturbation composed with the rotation) and on the coefficients of a
  24-component PCA basis of the finger pose (std 0.4; :class:`PosePCA`). The pose std is
  calibrated with :func:`calibrate_pose_std` so the input MPJPE is 23 ± 2 mm.
* :class:`TrackerNoise` — what a hand tracker feeding a teleoperation loop does: temporally
  correlated jitter (AR(1)), a constant flexion bias per finger, wrong bone lengths,
  measurement noise on the reported keypoints and dropped frames.

:func:`apply_noise` applies one model (or several in turn) to a :class:`PoseTrack` and
recomputes the keypoints with the hand's forward kinematics. Every draw comes from an
explicit seed; each model's parameters serialise with ``to_dict`` for the dataset manifest
and come back with :func:`noise_from_dict`.
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch

from gshoi import geometry as geo
from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, GshoiError, ShapeError
from gshoi.hand.topology import FINGER_JOINTS, FINGERS
from gshoi.io import atomic_path, load_npz

log = logging.getLogger(__name__)

PCA_FORMAT_VERSION = 1
POSE_UNITS = ("raw", "whitened")
DROP_MODES = ("hold", "nan")
_MIRROR_AA = np.array([-1.0, -1.0, 1.0])  # right ↔ left bone-local axis-angle (see OpenHand)

Seed = int | np.random.Generator | torch.Generator


def _streams(seed: Seed, n: int) -> list[np.random.Generator]:
    """``n`` independent generators from an int, a numpy Generator or a torch Generator."""
    if isinstance(seed, torch.Generator):
        seed = int(torch.randint(0, 2**62, (1,), generator=seed))
    if isinstance(seed, np.random.Generator):
        seed = int(seed.integers(0, 2**62))
    return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(n)]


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


def _compose_rotation(global_orient: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """axis-angle [F, 3] ∘ perturbation [F, 3] → exp(δ)·R as axis-angle (world-frame, about the wrist)."""
    R = geo.axis_angle_to_matrix(torch.from_numpy(np.asarray(global_orient, dtype=np.float64)))
    D = geo.axis_angle_to_matrix(torch.from_numpy(np.asarray(delta, dtype=np.float64)))
    return geo.matrix_to_axis_angle(D @ R).numpy()


def _paper(track: PoseTrack, model: PaperNoise, seed: Seed, hand) -> PoseTrack:
    F = len(track)
    r_t, r_r, r_p = _streams(seed, 3)
    trans = track.trans + r_t.normal(0.0, model.trans_std, (F, 3))
    go = _compose_rotation(track.global_orient, r_r.normal(0.0, model.rot_std, (F, 3)))
    delta = model.sample_pose_delta(F, r_p).reshape(F, 15, 3)
    if track.side == "left":
        delta = delta * _MIRROR_AA
    fingers = track.finger_pose + delta
    return _rebuild(track, hand, go, fingers, trans, track.shape)


# -- the tracker-like model ---------------------------------------------------------------------
@dataclass
class TrackerNoise:
    """A hand tracker's errors (defaults: a consumer optical tracker, order of magnitude).

    Jitter is a stationary AR(1) process per dimension, x_t = ρ x_{t−1} + √(1−ρ²) σ ε_t,
    with ρ = exp(−1 / (fps · jitter_tau)): std σ, lag-1 autocorrelation ρ. Finger jitter is
    on the bone-local Euler angles (flexion σ = ``finger_jitter_std``, twist and abduction
    ``off_axis_ratio`` times that). The per-finger bias is one N(bias_mean, bias_std²)
    draw per finger and track, added to the flexion of all three joints of that finger.
    Length mismatch perturbs the OpenHand shape (log global scale, 20 log bone factors).
    Dropped frames follow a two-state Markov chain with stationary rate ``drop_rate`` and
    mean run length ``drop_burst`` (the first frame is never dropped): the pose holds the
    last good frame; the observed keypoints (``extras["observed_keypoints"]``) hold too,
    or are NaN with ``drop_mode="nan"``. ``keypoint_std`` is white measurement noise on
    the observed keypoints only (the track's own keypoints stay FK-consistent).
    """

    kind: ClassVar[str] = "tracker"
    trans_jitter_std: float = 0.003  # m
    rot_jitter_std: float = 0.02  # rad
    finger_jitter_std: float = 0.04  # rad (flexion)
    off_axis_ratio: float = 0.3
    jitter_tau: float = 0.1  # s; 0 gives white jitter
    bias_mean: float = 0.0  # rad
    bias_std: float = 0.08  # rad
    scale_std: float = 0.03  # log global hand scale
    bone_length_std: float = 0.05  # log per-bone length factor
    keypoint_std: float = 0.002  # m
    drop_rate: float = 0.03
    drop_burst: float = 3.0  # frames
    drop_mode: str = "hold"
    clamp_to_limits: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("drop_mode", "clamp_to_limits", "bias_mean"):
                continue
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise GshoiError(f"TrackerNoise.{f.name} must be a finite number ≥ 0, got {v!r}")
        if self.drop_mode not in DROP_MODES:
            raise GshoiError(f"TrackerNoise.drop_mode must be one of {DROP_MODES}, got {self.drop_mode!r}")
        if not self.drop_rate < 1 or self.drop_burst < 1:
            raise GshoiError("TrackerNoise needs drop_rate < 1 and drop_burst ≥ 1 (frames)")
        if self.drop_rate > 0 and self.drop_rate / (1 - self.drop_rate) / self.drop_burst > 1:
            need = self.drop_rate / (1 - self.drop_rate)
            raise GshoiError(f"TrackerNoise: drop_rate {self.drop_rate} needs drop_burst ≥ {need:.3g} frames")

    def to_dict(self) -> dict:
        return {"kind": self.kind, **asdict(self)}

    def rho(self, fps: float) -> float:
        """Lag-1 autocorrelation of the jitter at a frame rate."""
        return math.exp(-1.0 / (fps * self.jitter_tau)) if self.jitter_tau > 0 else 0.0


def ar1(rng: np.random.Generator, n: int, shape: tuple[int, ...], std: float, rho: float) -> np.ndarray:
    """[n, *shape] stationary AR(1) noise: marginal std ``std``, lag-1 autocorrelation ``rho``."""
    x = np.empty((n, *shape))
    eps = rng.standard_normal((n, *shape))
    x[0] = std * eps[0]
    k = std * math.sqrt(max(1.0 - rho * rho, 0.0))
    for t in range(1, n):
        x[t] = rho * x[t - 1] + k * eps[t]
    return x


def drop_mask(rng: np.random.Generator, n: int, rate: float, burst: float) -> np.ndarray:
    """[n] bool: a two-state Markov chain with stationary drop rate and mean run length ``burst``."""
    out = np.zeros(n, dtype=bool)
    if rate <= 0 or n < 2:
        return out
    p_end = 1.0 / burst
    p_start = rate / (1.0 - rate) * p_end
    u = rng.random(n)
    for t in range(1, n):
        out[t] = (u[t] >= p_end) if out[t - 1] else (u[t] < p_start)
    return out


_FINGER_OF_JOINT = np.zeros(15, dtype=np.int64)
for _i, _f in enumerate(FINGERS):
    _FINGER_OF_JOINT[np.asarray(FINGER_JOINTS[_f]) - 1] = _i


def _tracker(track: PoseTrack, model: TrackerNoise, seed: Seed, hand) -> PoseTrack:
    F = len(track)
    rng_j, rng_b, rng_s, rng_d, rng_k = _streams(seed, 5)
    rho = model.rho(track.fps)
    shape = track.shape.astype(np.float64).copy()
    if model.scale_std > 0 or model.bone_length_std > 0:
        if len(shape) != 21:
            raise GshoiError(
                f"finger-length mismatch needs the OpenHand shape (21 values), this track has {len(shape)}; "
                "set scale_std = bone_length_std = 0 for other hand models"
            )
        shape[0] += rng_s.normal(0.0, model.scale_std)
        shape[1:] += rng_s.normal(0.0, model.bone_length_std, 20)
    trans = track.trans + ar1(rng_j, F, (3,), model.trans_jitter_std, rho)
    go = _compose_rotation(track.global_orient, ar1(rng_j, F, (3,), model.rot_jitter_std, rho))
    bias = rng_b.normal(model.bias_mean, model.bias_std, 5)  # [5] thumb, index, middle, ring, pinky
    pose = torch.from_numpy(np.concatenate([go[:, None], track.finger_pose], 1))
    euler = hand.pose_to_euler(pose).double()  # [F, 15, 3]
    jit = ar1(rng_j, F, (15, 3), model.finger_jitter_std, rho)
    jit[..., :2] *= model.off_axis_ratio
    jit[..., 2] += bias[_FINGER_OF_JOINT]
    euler = euler + torch.from_numpy(jit)
    if model.clamp_to_limits:
        lim = hand.limits.to(euler)
        euler = torch.maximum(torch.minimum(euler, lim[..., 1]), lim[..., 0])
    fingers = hand.euler_to_pose(euler, torch.from_numpy(go)).numpy()[:, 1:]
    dropped = drop_mask(rng_d, F, model.drop_rate, model.drop_burst)
    keep = np.maximum.accumulate(np.where(dropped, 0, np.arange(F)))  # index of the last good frame
    go, fingers, trans = go[keep], fingers[keep], trans[keep]
    out = _rebuild(track, hand, go, fingers, trans, shape)
    observed = out.keypoints.astype(np.float64) + rng_k.normal(0.0, model.keypoint_std, (F, 21, 3))
    observed = observed[keep]
    if model.drop_mode == "nan":
        observed[dropped] = np.nan
    out.extras.update(
        observed_keypoints=observed.astype(np.float32), dropped=dropped, finger_bias=bias.astype(np.float32)
    )
    return out


# -- applying ----------------------------------------------------------------------------------
NoiseModel = PaperNoise | TrackerNoise


@lru_cache(maxsize=2)
def _openhand(side: str):
    from gshoi.hand import OpenHand

    return OpenHand(side=side)


def _hand_for(track: PoseTrack, hand):
    if hand is not None:
        return hand
    if track.hand_model != "openhand":
        raise GshoiError(f"track uses hand model {track.hand_model!r}: pass hand=... to apply_noise")
    return _openhand(track.side)


def _rebuild(track: PoseTrack, hand, go, fingers, trans, shape) -> PoseTrack:
    """A copy of ``track`` with new pose/trans/shape and keypoints recomputed by FK."""
    pose = torch.from_numpy(np.concatenate([np.asarray(go)[:, None], np.asarray(fingers)], 1)).float()
    shape_t = torch.as_tensor(np.asarray(shape), dtype=torch.float32)
    with torch.no_grad():
        kp = hand.forward(pose, torch.as_tensor(np.asarray(trans), dtype=torch.float32), shape_t).keypoints
    return replace(
        track,
        global_orient=np.asarray(go, dtype=np.float32),
        finger_pose=np.asarray(fingers, dtype=np.float32),
        trans=np.asarray(trans, dtype=np.float32),
        shape=np.asarray(shape, dtype=np.float32),
        keypoints=kp.numpy(),
        extras=dict(track.extras),
    )


def apply_noise(
    track: PoseTrack, model: NoiseModel | Sequence[NoiseModel], seed: Seed, *, hand=None
) -> PoseTrack:
    """The noisy copy of ``track`` under ``model`` (or several models, applied in order).

    ``seed``: an int, a ``numpy.random.Generator`` or a ``torch.Generator``; the same seed
    gives the same track bit for bit. Keypoints are recomputed with ``hand`` (default: the
    OpenHand of the track's side). Tracker noise adds ``extras`` ``observed_keypoints``
    [F, 21, 3], ``dropped`` [F] and ``finger_bias`` [5] (rad; thumb … pinky).
    """
    models = list(model) if isinstance(model, Sequence) else [model]
    hand = _hand_for(track, hand)
    seeds = _streams(seed, len(models))
    out = track
    for m, s in zip(models, seeds, strict=True):
        if isinstance(m, PaperNoise):
            out = _paper(out, m, s, hand)
        elif isinstance(m, TrackerNoise):
            out = _tracker(out, m, s, hand)
        else:
            raise GshoiError(f"unknown noise model {type(m).__name__}; use PaperNoise or TrackerNoise")
    return out


def noise_from_dict(d: dict, pca: PosePCA | None = None) -> NoiseModel:
    """Rebuild a model from its ``to_dict()`` (a manifest entry); paper noise takes its ``pca`` here."""
    kinds = {"paper": PaperNoise, "tracker": TrackerNoise}
    d = dict(d)
    kind = d.pop("kind", None)
    if kind not in kinds:
        raise GshoiError(f"noise entry has kind {kind!r}; expected one of {sorted(kinds)}")
    cls = kinds[kind]
    digest = d.pop("pca_digest", None)
    d.pop("n_components", None)
    names = {f.name for f in fields(cls)} - {"pca"}
    unknown = sorted(set(d) - names)
    if unknown:
        raise GshoiError(f"{kind} noise entry has unknown fields {unknown}; known: {sorted(names)}")
    if cls is PaperNoise:
        if pca is not None and digest is not None and pca.digest() != digest:
            raise GshoiError(f"pose PCA digest {pca.digest()} does not match the manifest's {digest}")
        return PaperNoise(**d, pca=pca)
    return TrackerNoise(**d)


# -- PCA training poses and calibration --------------------------------------------------------
def sample_grasp_like_poses(
    n: int,
    seed: Seed = 0,
    *,
    hand=None,
    spread: float = 0.2,
    names: Sequence[str] = ("open", "fist", "pinch", "grasp", "point"),
) -> torch.Tensor:
    """[n, 16, 3] right-hand poses around the named poses: a stand-in PCA training set.

    Each pose blends two named poses (:mod:`gshoi.hand.poses`) with a uniform weight, adds
    Gaussian variation of std ``spread`` × (joint range) / 4 to every Euler angle, clips to
    the joint limits and takes a uniformly random global orientation. The benchmark's basis
    is fitted on synthetic grasps instead; this set serves tests and quick experiments.
    """
    from gshoi.hand.poses import named_euler

    hand = hand if hand is not None else _openhand("right")
    (rng,) = _streams(seed, 1)
    E = torch.stack([named_euler(k, torch.float64) for k in names]).numpy()  # [P, 15, 3]
    i, j = rng.integers(len(E), size=(2, n))
    w = rng.uniform(0.0, 1.0, (n, 1, 1))
    lim = hand.limits.double().numpy()  # [15, 3, 2]
    e = (1 - w) * E[i] + w * E[j] + rng.standard_normal((n, 15, 3)) * spread * (lim[..., 1] - lim[..., 0]) / 4
    e = np.clip(e, lim[..., 0], lim[..., 1])
    q = rng.standard_normal((n, 4))
    go = geo.quaternion_to_axis_angle(torch.from_numpy(q / np.linalg.norm(q, axis=1, keepdims=True)))
    return hand.euler_to_pose(torch.from_numpy(e), go).float()


@dataclass
class Calibration:
    """Result of :func:`calibrate_pose_std` (MPJPE over the 21 keypoints, mm)."""

    pose_std: float  # found, in pose_unit
    pose_unit: str
    target_mm: float
    mpjpe_mm: float  # at pose_std, on the draws the search used
    validation_mpjpe_mm: float  # at pose_std, on fresh draws
    nominal_mpjpe_mm: float  # at the paper's pose std 0.4
    trans_only_mm: float  # translation noise alone
    rot_only_mm: float  # rotation noise alone
    pose_only_mm: float  # pose noise alone, at pose_std
    component_share: list[float]  # per PCA component: share of the pose noise's mean squared error
    trans_std: float
    rot_std: float
    n_frames: int
    seed: int

    def to_dict(self) -> dict:
        return asdict(self)

    def noise(self, pca: PosePCA) -> PaperNoise:
        """The calibrated :class:`PaperNoise`."""
        return PaperNoise(self.trans_std, self.rot_std, self.pose_std, self.pose_unit, pca)


def _frames_of(poses, shape) -> tuple[torch.Tensor, torch.Tensor | None]:
    if isinstance(poses, PoseTrack):
        poses = [poses]
    if isinstance(poses, Sequence) and poses and isinstance(poses[0], PoseTrack):
        if any(t.side != "right" for t in poses):
            raise GshoiError("calibrate_pose_std works on right-hand tracks (mirror left ones first)")
        pose = torch.cat([t.pose for t in poses])
        shape = torch.cat([torch.from_numpy(np.tile(t.shape, (len(t), 1))) for t in poses])
        return pose.float(), shape.float()
    pose = torch.as_tensor(np.asarray(poses) if not isinstance(poses, torch.Tensor) else poses).float()
    if pose.dim() != 3 or pose.shape[1:] != (16, 3):
        raise ShapeError(f"calibration poses must be [N, 16, 3] (or PoseTracks), got {tuple(pose.shape)}")
    if shape is not None:
        shape = torch.as_tensor(shape).float()
        shape = shape.expand(len(pose), -1) if shape.dim() == 1 else shape
    return pose, shape


def calibrate_pose_std(
    poses,
    pca: PosePCA,
    *,
    shape=None,
    hand=None,
    trans_std: float = 0.01,
    rot_std: float = 0.05,
    pose_unit: str = "raw",
    target_mm: float = 23.0,
    n_frames: int = 1000,
    seed: int = 0,
    max_std: float = 8.0,
) -> Calibration:
    """Search the PCA pose-noise std so the paper noise's input MPJPE is ``target_mm``.

    ``poses``: [N, 16, 3] right-hand poses (with optional ``shape`` [S] or [N, S]) or
    PoseTracks; up to ``n_frames`` are drawn. The noise draws are fixed (common random
    numbers), so MPJPE is a smooth increasing function of the std and Brent's method finds
    the root to 1e-4; a fresh set of draws then validates the result. Also reports the
    MPJPE at the paper's nominal 0.4, of each noise source alone and each component's share.
    """
    from scipy.optimize import brentq

    hand = hand if hand is not None else _openhand("right")
    pose, shp = _frames_of(poses, shape)
    r_sel, r_a, r_b = _streams(seed, 3)
    sel = r_sel.choice(len(pose), size=min(n_frames, len(pose)), replace=False)
    pose = pose[sel]
    shp = None if shp is None else shp[sel]
    n = len(pose)
    go0, f0 = pose[:, 0].double().numpy(), pose[:, 1:].reshape(n, 45).double().numpy()
    zero = torch.zeros(n, 3)

    def kp(go, fingers, trans, shapes=None) -> torch.Tensor:
        p = torch.from_numpy(np.concatenate([go[:, None], fingers.reshape(-1, 15, 3)], 1)).float()
        with torch.no_grad():
            s = shp if shapes is None else shapes
            return hand.forward(p, torch.as_tensor(trans).float(), s).keypoints

    ref = kp(go0, f0, zero)
    scale = pca._scale(_check_unit(pose_unit) == "whitened")

    def err(k: torch.Tensor) -> float:
        return float((k - ref).norm(dim=-1).mean()) * 1e3

    def draws(rng):
        t = rng.normal(0.0, trans_std, (n, 3))
        go = _compose_rotation(go0, rng.normal(0.0, rot_std, (n, 3)))
        return t, go, rng.standard_normal((n, pca.n_components)) * scale @ pca.components

    t_a, go_a, d_a = draws(r_a)

    def mpjpe(s: float, t=t_a, go=go_a, d=d_a) -> float:
        return err(kp(go, f0 + s * d, t))

    base = mpjpe(0.0)
    if base >= target_mm:
        raise GshoiError(
            f"translation ({trans_std} m) and rotation ({rot_std} rad) noise alone give {base:.1f} mm "
            f"≥ the {target_mm} mm target; lower them"
        )
    hi = 0.5
    while mpjpe(hi) < target_mm:
        hi *= 2
        if hi > max_std:
            raise GshoiError(f"pose noise up to std {max_std} ({pose_unit}) does not reach {target_mm} mm")
    s = float(brentq(lambda x: mpjpe(x) - target_mm, 0.0, hi, xtol=1e-4))
    t_b, go_b, d_b = draws(r_b)
    m = min(n, 200)  # per-component shares on a subset: K × m frames in one batch
    K = pca.n_components
    zc = np.random.default_rng(seed).standard_normal((K, m)) * s * scale[:, None]  # [K, m]
    fc = f0[None, :m] + zc[..., None] * pca.components[:, None, :]  # [K, m, 45]
    kc = kp(np.tile(go0[:m], (K, 1)), fc.reshape(K * m, 45), torch.zeros(K * m, 3)) if shp is None else None
    if kc is None:  # per-frame shapes: evaluate component by component
        kc = torch.cat([kp(go0[:m], fc[k], zero[:m], shp[:m]) for k in range(K)])
    mse = ((kc.reshape(K, m, 21, 3) - ref[None, :m]) ** 2).sum(-1).mean((1, 2)).double().numpy()
    cal = Calibration(
        pose_std=s, pose_unit=pose_unit, target_mm=target_mm, mpjpe_mm=mpjpe(s),
        validation_mpjpe_mm=mpjpe(s, t_b, go_b, d_b), nominal_mpjpe_mm=mpjpe(0.4),
        trans_only_mm=err(kp(go0, f0, t_a)), rot_only_mm=err(kp(go_a, f0, zero)),
        pose_only_mm=err(kp(go0, f0 + s * d_a, zero)), component_share=(mse / mse.sum()).tolist(),
        trans_std=trans_std, rot_std=rot_std, n_frames=n, seed=int(seed),
    )  # fmt: skip
    log.info(
        "pose noise calibrated: std %.4f (%s) gives %.2f mm (fresh draws %.2f mm; %.2f mm at 0.4); "
        "alone: translation %.2f, rotation %.2f, pose %.2f mm",
        s, pose_unit, cal.mpjpe_mm, cal.validation_mpjpe_mm, cal.nominal_mpjpe_mm,
        cal.trans_only_mm, cal.rot_only_mm, cal.pose_only_mm,
    )  # fmt: skip
    return cal
