"""Calibrating the noise models to a target input MPJPE.

* :func:`calibrate_pose_std`: the paper protocol's PCA pose std for its 23 mm input MPJPE.
* :func:`calibrate_tracker_scale`: one factor on every error magnitude of a
  :class:`~gshoi.data.noise_tracker.TrackerNoise` (:meth:`~TrackerNoise.scaled`) for a stated
  tracker MPJPE (default 17.5 mm), on whole tracks (its jitter is correlated in time), with the
  objects' meshes for the occlusion term.

Both fix their noise draws (common random numbers), so the MPJPE is a continuous increasing
function of the searched value and Brent's method finds the root; fresh draws validate it.
:func:`sample_grasp_like_poses` is a stand-in pose set for tests and quick experiments.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import torch

from gshoi import geometry as geo
from gshoi.data.noise_base import Seed, _compose_rotation, _openhand, _streams
from gshoi.data.noise_paper import PaperNoise, PosePCA, _check_unit
from gshoi.data.noise_tracker import Occluder, TrackerNoise, _tracker, track_occlusion
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError, ShapeError

log = logging.getLogger(__name__)


# -- the paper protocol's pose std ------------------------------------------------------------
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


def _solve_for(f, target: float, hi: float, limit: float, too_far: str) -> float:
    """The x in [0, hi·2^k] with f(x) = target, f increasing from f(0) < target: ``hi`` doubled
    until f(hi) ≥ target (GshoiError ``too_far`` past ``limit``), then Brent's method."""
    from scipy.optimize import brentq

    while f(hi) < target:
        hi *= 2
        if hi > limit:
            raise GshoiError(too_far)
    return float(brentq(lambda x: f(x) - target, 0.0, hi, xtol=1e-4))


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
    s = _solve_for(
        mpjpe,
        target_mm,
        0.5,
        max_std,
        f"pose noise up to std {max_std} ({pose_unit}) does not reach {target_mm} mm",
    )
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


# -- the tracker model's scale -------------------------------------------------------------------
@dataclass
class TrackerCalibration:
    """Result of :func:`calibrate_tracker_scale` (MPJPE over the 21 keypoints of all frames, mm)."""

    scale: float  # found: TrackerNoise.scaled(scale)
    target_mm: float
    mpjpe_mm: float  # at scale, on the draws the search used
    validation_mpjpe_mm: float  # at scale, on fresh draws
    nominal_mpjpe_mm: float  # at scale 1 (the model as given)
    floor_mpjpe_mm: float  # at scale 0: what the dropped frames alone give
    occluded_fraction: float  # of the keypoints of all frames, from the model's camera (0 without meshes)
    n_tracks: int
    n_frames: int
    seed: int
    base: dict  # the unscaled model (TrackerNoise.to_dict)

    def to_dict(self) -> dict:
        return asdict(self)

    def noise(self) -> TrackerNoise:
        """The calibrated :class:`TrackerNoise`."""
        return TrackerNoise(**{k: v for k, v in self.base.items() if k != "kind"}).scaled(self.scale)


def calibrate_tracker_scale(
    tracks: Sequence[PoseTrack],
    model: TrackerNoise | None = None,
    *,
    meshes: Sequence | None = None,
    hand=None,
    target_mm: float = 17.5,
    seed: int = 0,
    max_scale: float = 64.0,
) -> TrackerCalibration:
    """Search the factor on ``model``'s error magnitudes so its MPJPE on ``tracks`` is ``target_mm``.

    ``tracks``: ground-truth PoseTracks (whole tracks: the jitter is correlated in time);
    ``meshes``: one object mesh (or :class:`~gshoi.data.noise_tracker.Occluder`, or None) per
    track for the occlusion term. MPJPE is frame-weighted over the tracks. The occlusion masks
    and every track's noise seed are fixed, so the MPJPE is a continuous function of the
    factor; Brent's method finds it to 1e-4 and fresh seeds validate it.
    """

    from gshoi.data.noise_base import _hand_for

    model = model if model is not None else TrackerNoise()
    tracks = list(tracks)
    if not tracks:
        raise GshoiError("calibrate_tracker_scale needs at least one track")
    meshes = [None] * len(tracks) if meshes is None else list(meshes)
    if len(meshes) != len(tracks):
        raise GshoiError(
            f"calibrate_tracker_scale: {len(meshes)} meshes for {len(tracks)} tracks (one per track)"
        )
    hands = [_hand_for(t, hand) for t in tracks]
    occluders: dict[int, Occluder] = {}
    occ = []
    for t, m in zip(tracks, meshes, strict=True):
        if m is None:
            occ.append(None)
            continue
        o = occluders.setdefault(id(m), Occluder.of(m))
        occ.append(track_occlusion(t, model, o))
    r_a, r_b = _streams(seed, 2)
    seeds_a, seeds_b = r_a.integers(0, 2**62, len(tracks)), r_b.integers(0, 2**62, len(tracks))
    n_frames = sum(len(t) for t in tracks)

    def mpjpe(s: float, seeds=seeds_a) -> float:
        m = model.scaled(s)
        total = 0.0
        for t, h, o, sd in zip(tracks, hands, occ, seeds, strict=True):
            out = _tracker(t, m, int(sd), h, o)
            err = np.linalg.norm(out.keypoints.astype(np.float64) - t.keypoints.astype(np.float64), axis=-1)
            total += float(err.mean(1).sum())
        return total / n_frames * 1e3

    floor = mpjpe(0.0)
    if floor >= target_mm:
        raise GshoiError(
            f"the tracker's dropped frames alone give {floor:.1f} mm ≥ the {target_mm} mm target; "
            "lower drop_rate or raise the target"
        )
    s = _solve_for(
        mpjpe,
        target_mm,
        1.0,
        max_scale,
        f"tracker noise scaled up to {max_scale} does not reach {target_mm} mm",
    )
    hidden = [o for o in occ if o is not None]
    cal = TrackerCalibration(
        scale=s, target_mm=float(target_mm), mpjpe_mm=mpjpe(s), validation_mpjpe_mm=mpjpe(s, seeds_b),
        nominal_mpjpe_mm=mpjpe(1.0), floor_mpjpe_mm=floor,
        occluded_fraction=float(sum(o.sum() for o in hidden) / (21 * n_frames)) if hidden else 0.0,
        n_tracks=len(tracks), n_frames=n_frames, seed=int(seed), base=model.to_dict(),
    )  # fmt: skip
    log.info(
        "tracker noise calibrated: scale %.4f gives %.2f mm (fresh draws %.2f mm; %.2f mm at scale 1, "
        "%.2f mm from drops alone); %.1f %% of keypoints occluded",
        s, cal.mpjpe_mm, cal.validation_mpjpe_mm, cal.nominal_mpjpe_mm, floor, 100 * cal.occluded_fraction,
    )  # fmt: skip
    return cal
