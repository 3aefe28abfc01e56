"""A tracker-like noise model: correlated jitter, finger biases, wrong bones, drops, occlusion.

:class:`TrackerNoise` models what a hand tracker feeding a teleoperation loop does. Its rigid
jitter is drawn in the world frame (:mod:`gshoi.data.noise_base`); with the object's mesh it
also tests, per frame and keypoint, whether the object hides the keypoint from a fixed
virtual camera (:func:`occluded_keypoints`) and gives the fingers it hides larger errors.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import ClassVar

import numpy as np
import torch

from gshoi.data.noise_base import (
    Seed,
    _compose_rotation,
    _rebuild,
    _streams,
    camera_in_object_frame,
    hold_in_world,
    object_pose,
    points_held_in_world,
    to_object_frame,
)
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError, ShapeError, require
from gshoi.hand.topology import FINGER_JOINTS, FINGER_KEYPOINTS, FINGERS

DROP_MODES = ("hold", "nan")
#: Head-mounted viewpoint (world frame, z up, the object resting on the table z = 0 at the origin):
#: 0.4 m above the table and 0.3 m in front of the object, on the user's side (−y).
DEFAULT_CAMERA = (0.0, -0.3, 0.4)


@dataclass
class TrackerNoise:
    """A hand tracker's errors (defaults: a consumer optical tracker, order of magnitude).

    Jitter is a stationary AR(1) process per dimension, x_t = ρ x_{t−1} + √(1−ρ²) σ ε_t,
    with ρ = exp(−1 / (fps · jitter_tau)): std σ, lag-1 autocorrelation ρ; the wrist's
    translation and rotation jitter are drawn in the world frame. Finger jitter is on the
    bone-local Euler angles (flexion σ = ``finger_jitter_std``, twist and abduction
    ``off_axis_ratio`` times that). The per-finger bias is one N(bias_mean, bias_std²)
    draw per finger and track, added to the flexion of all three joints of that finger.
    Length mismatch perturbs the OpenHand shape (log global scale, 20 log bone factors).
    Dropped frames follow a two-state Markov chain with stationary rate ``drop_rate`` and
    mean run length ``drop_burst`` (the first frame is never dropped): the pose holds the
    last good frame's world pose; the observed keypoints (``extras["observed_keypoints"]``)
    hold too, or are NaN with ``drop_mode="nan"``. ``keypoint_std`` is white measurement
    noise on the observed keypoints only (the track's own keypoints stay FK-consistent).

    **Occlusion** (only when :func:`~gshoi.data.noise.apply_noise` gets the object mesh): a
    keypoint is occluded when the segment from ``camera`` (world frame, metres) to it crosses
    the mesh more than ``occlusion_margin`` before the keypoint (so a fingertip touching
    the near side still counts as seen). A finger with an occluded keypoint gets, while
    occluded, extra AR(1) flexion jitter (``occluded_jitter_std``) and a drift: a flexion
    offset N(0, ``occluded_drift_std``²) drawn when the occlusion starts, which the finger
    approaches with time constant ``occluded_drift_tau`` while it stays hidden (the tracker
    falls back on its prior) and which decays with ``occluded_recover_tau`` once the finger
    is seen again; occluded observed keypoints get extra white noise ``occluded_keypoint_std``.

    :meth:`scaled` multiplies every error magnitude by one factor (what
    :func:`~gshoi.data.noise_calibrate.calibrate_tracker_scale` searches).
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
    camera: tuple[float, float, float] = DEFAULT_CAMERA  # world frame, m
    occlusion_margin: float = 0.005  # m
    occluded_jitter_std: float = 0.1  # rad (flexion, AR(1) at jitter_tau)
    occluded_drift_std: float = 0.15  # rad
    occluded_drift_tau: float = 0.3  # s
    occluded_recover_tau: float = 0.15  # s
    occluded_keypoint_std: float = 0.006  # m

    #: The error magnitudes :meth:`scaled` multiplies (rates, time constants and geometry stay).
    SCALED: ClassVar[tuple[str, ...]] = (
        "trans_jitter_std", "rot_jitter_std", "finger_jitter_std", "bias_mean", "bias_std", "scale_std",
        "bone_length_std", "keypoint_std", "occluded_jitter_std", "occluded_drift_std",
        "occluded_keypoint_std",
    )  # fmt: skip

    def __post_init__(self) -> None:
        cam = tuple(self.camera) if isinstance(self.camera, list | tuple | np.ndarray) else ()
        if len(cam) != 3 or not all(isinstance(c, int | float) and math.isfinite(c) for c in cam):
            raise GshoiError(f"TrackerNoise.camera must be 3 finite numbers (world, m), got {self.camera!r}")
        self.camera = tuple(float(c) for c in cam)
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("drop_mode", "clamp_to_limits", "bias_mean", "camera"):
                continue
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise GshoiError(f"TrackerNoise.{f.name} must be a finite number ≥ 0, got {v!r}")
        if not (isinstance(self.bias_mean, int | float) and math.isfinite(self.bias_mean)):
            raise GshoiError(f"TrackerNoise.bias_mean must be a finite number, got {self.bias_mean!r}")
        if self.drop_mode not in DROP_MODES:
            raise GshoiError(f"TrackerNoise.drop_mode must be one of {DROP_MODES}, got {self.drop_mode!r}")
        if not self.drop_rate < 1 or self.drop_burst < 1:
            raise GshoiError("TrackerNoise needs drop_rate < 1 and drop_burst ≥ 1 (frames)")
        if self.drop_rate > 0 and self.drop_rate / (1 - self.drop_rate) / self.drop_burst > 1:
            need = self.drop_rate / (1 - self.drop_rate)
            raise GshoiError(f"TrackerNoise: drop_rate {self.drop_rate} needs drop_burst ≥ {need:.3g} frames")

    def to_dict(self) -> dict:
        d = {"kind": self.kind, **asdict(self)}
        d["camera"] = list(self.camera)
        return d

    def rho(self, fps: float) -> float:
        """Lag-1 autocorrelation of the jitter at a frame rate."""
        return math.exp(-1.0 / (fps * self.jitter_tau)) if self.jitter_tau > 0 else 0.0

    def scaled(self, factor: float) -> TrackerNoise:
        """The same model with every error magnitude (:attr:`SCALED`) multiplied by ``factor``.

        The draws of a seed are linear in these magnitudes, so for a fixed seed the noise
        grows continuously with the factor (drops and occlusion do not depend on it).
        """
        if not (math.isfinite(factor) and factor >= 0):
            raise GshoiError(f"TrackerNoise.scaled: the factor must be a finite number ≥ 0, got {factor!r}")
        return replace(self, **{k: getattr(self, k) * factor for k in self.SCALED})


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
#: [5, 21] which keypoints belong to which finger (the wrist to none).
_FINGER_KEYPOINTS = np.zeros((5, 21), dtype=bool)
for _i, _f in enumerate(FINGERS):
    _FINGER_KEYPOINTS[_i, list(FINGER_KEYPOINTS[_f])] = True


# -- occlusion -----------------------------------------------------------------------------------
class Occluder:
    """An object mesh prepared for segment tests (libigl AABB tree); build once per mesh."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        igl = require("igl", "data")
        self.V = np.ascontiguousarray(vertices, dtype=np.float64)
        self.F = np.ascontiguousarray(faces, dtype=np.int64)
        if self.V.ndim != 2 or self.V.shape[1] != 3 or self.F.ndim != 2 or self.F.shape[1] != 3:
            raise ShapeError(f"occluder mesh needs vertices [V, 3] and faces [T, 3], got {self.V.shape}, "
                             f"{self.F.shape}")  # fmt: skip
        self.tree = igl.AABB()
        self.tree.init(self.V, self.F)

    @classmethod
    def of(cls, mesh) -> Occluder:
        """From an Occluder (returned as is) or anything with ``vertices`` and ``faces``."""
        return mesh if isinstance(mesh, Occluder) else cls(mesh.vertices, mesh.faces)

    def hides(self, origins: np.ndarray, targets: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """origins, targets: [N, 3] → [N] bool: the segment crosses the mesh before ``margin`` of its end."""
        o = np.ascontiguousarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(targets, dtype=np.float64).reshape(-1, 3) - o
        n = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.ascontiguousarray(d * np.clip(1.0 - margin / np.maximum(n, 1e-12), 0.0, 1.0))
        if not (np.isfinite(o).all() and np.isfinite(d).all()):
            raise GshoiError("occlusion test: camera and keypoints must be finite")
        fid, _, _ = self.tree.intersect_ray_first(self.V, self.F, o, d, 1.0)
        return np.asarray(fid) >= 0


def occluded_keypoints(keypoints: np.ndarray, camera: np.ndarray, mesh, margin: float = 0.005) -> np.ndarray:
    """keypoints: [F, 21, 3], camera: [F, 3] or [3], both in the object frame → [F, 21] bool.

    True where the object (``mesh``: a trimesh, anything with ``vertices``/``faces``, or an
    :class:`Occluder`) lies on the segment camera → keypoint more than ``margin`` before it.
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    if kp.ndim != 3 or kp.shape[2] != 3:
        raise ShapeError(f"occluded_keypoints: keypoints must be [F, K, 3], got {kp.shape}")
    cam = np.broadcast_to(np.asarray(camera, dtype=np.float64).reshape(-1, 3), (len(kp), 3))
    origins = np.repeat(cam, kp.shape[1], axis=0)
    return Occluder.of(mesh).hides(origins, kp.reshape(-1, 3), margin).reshape(kp.shape[:2])


def track_occlusion(track: PoseTrack, model: TrackerNoise, mesh) -> np.ndarray:
    """[F, 21] bool: the track's keypoints the object hides from ``model.camera`` (world frame)."""
    R, t = object_pose(track)
    return occluded_keypoints(
        track.keypoints, camera_in_object_frame(model.camera, R, t), mesh, model.occlusion_margin
    )


def _occlusion_flexion(rng: np.random.Generator, hidden: np.ndarray, model: TrackerNoise, fps: float):
    """hidden: [F, 5] fingers with an occluded keypoint → extra flexion [F, 5] (rad): gated AR(1)
    jitter plus a drift towards an offset drawn when the occlusion began, undone once seen."""
    F = len(hidden)
    jit = ar1(rng, F, (5,), model.occluded_jitter_std, model.rho(fps)) * hidden
    b = rng.normal(0.0, model.occluded_drift_std, (F, 5))
    start = hidden & ~np.vstack([np.zeros((1, 5), bool), hidden[:-1]])
    first = np.maximum.accumulate(np.where(start, np.arange(F)[:, None], 0), axis=0)
    goal = np.where(hidden, np.take_along_axis(b, first, 0), 0.0)  # this occlusion's offset; 0 when seen

    def keep(tau: float) -> float:  # per-frame factor of a first-order approach
        return math.exp(-1.0 / (fps * tau)) if tau > 0 else 0.0

    a = np.where(hidden, keep(model.occluded_drift_tau), keep(model.occluded_recover_tau))
    drift = np.zeros((F, 5))
    d = np.zeros(5)
    for f in range(F):
        d = goal[f] + (d - goal[f]) * a[f]
        drift[f] = d
    return jit + drift


# -- the model -----------------------------------------------------------------------------------
def _tracker(
    track: PoseTrack, model: TrackerNoise, seed: Seed, hand, occluded: np.ndarray | None = None
) -> PoseTrack:
    """Tracker noise on one track; ``occluded`` [F, 21] (from :func:`track_occlusion`) or None."""
    F = len(track)
    rng_j, rng_b, rng_s, rng_d, rng_k, rng_o, rng_ok = _streams(seed, 7)
    rho = model.rho(track.fps)
    R, t_obj = object_pose(track)
    shape = track.shape.astype(np.float64).copy()
    if model.scale_std > 0 or model.bone_length_std > 0:
        if len(shape) != 21:
            raise GshoiError(
                f"finger-length mismatch needs the OpenHand shape (21 values), this track has {len(shape)}; "
                "set scale_std = bone_length_std = 0 for other hand models"
            )
        shape[0] += rng_s.normal(0.0, model.scale_std)
        shape[1:] += rng_s.normal(0.0, model.bone_length_std, 20)
    trans = track.trans + to_object_frame(ar1(rng_j, F, (3,), model.trans_jitter_std, rho), R)
    go = _compose_rotation(
        track.global_orient, to_object_frame(ar1(rng_j, F, (3,), model.rot_jitter_std, rho), R)
    )
    bias = rng_b.normal(model.bias_mean, model.bias_std, 5)  # [5] thumb, index, middle, ring, pinky
    pose = torch.from_numpy(np.concatenate([go[:, None], track.finger_pose], 1))
    euler = hand.pose_to_euler(pose).double()  # [F, 15, 3]
    jit = ar1(rng_j, F, (15, 3), model.finger_jitter_std, rho)
    jit[..., :2] *= model.off_axis_ratio
    jit[..., 2] += bias[_FINGER_OF_JOINT]
    if occluded is not None:
        if occluded.shape != (F, 21):
            raise ShapeError(f"occlusion mask must be [{F}, 21], got {occluded.shape}")
        hidden = (occluded[:, None, :] & _FINGER_KEYPOINTS[None]).any(-1)  # [F, 5]
        jit[..., 2] += _occlusion_flexion(rng_o, hidden, model, track.fps)[:, _FINGER_OF_JOINT]
    euler = euler + torch.from_numpy(jit)
    if model.clamp_to_limits:
        lim = hand.limits.to(euler)
        euler = torch.maximum(torch.minimum(euler, lim[..., 1]), lim[..., 0])
    fingers = hand.euler_to_pose(euler, torch.from_numpy(go)).numpy()[:, 1:]
    dropped = drop_mask(rng_d, F, model.drop_rate, model.drop_burst)
    keep = np.maximum.accumulate(np.where(dropped, 0, np.arange(F)))  # index of the last good frame
    static = getattr(track, "static", True)
    if static:  # the object frame does not move: holding there is holding in the world
        go, fingers, trans = go[keep], fingers[keep], trans[keep]
    else:
        with torch.no_grad():  # the wrist's rest position, which the global rotation turns about
            rest = hand.forward(
                torch.zeros(1, 16, 3), torch.zeros(1, 3), torch.from_numpy(shape).float()[None]
            )
        root = rest.keypoints[0, 0].double().numpy()
        fingers = fingers[keep]
        go, trans = hold_in_world(keep, R, t_obj, go, trans, root)
    out = _rebuild(track, hand, go, fingers, trans, shape)
    observed = out.keypoints.astype(np.float64) + to_object_frame(
        rng_k.normal(0.0, model.keypoint_std, (F, 21, 3)), R
    )
    extras = {}
    if occluded is not None:
        extra = rng_ok.normal(0.0, model.occluded_keypoint_std, (F, 21, 3)) * occluded[..., None]
        observed = observed + to_object_frame(extra, R)
        extras["occluded"] = occluded.copy()
    observed = observed[keep] if static else points_held_in_world(keep, R, t_obj, observed)
    if model.drop_mode == "nan":
        observed[dropped] = np.nan
    out.extras.update(
        observed_keypoints=observed.astype(np.float32), dropped=dropped, finger_bias=bias.astype(np.float32),
        **extras,
    )  # fmt: skip
    return out
