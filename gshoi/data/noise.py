"""Noise models for hand pose tracks: the paper's protocol and a tracker-like model.

* :class:`PaperNoise` (:mod:`gshoi.data.noise_paper`) — GeneOH's protocol, which the paper
  follows: i.i.d. Gaussian noise per frame on the translation (std 0.01 m), on the global
  rotation (std 0.05 rad, an axis-angle perturbation composed with the rotation) and on the
  coefficients of a 24-component PCA basis of the finger pose (std 0.4; :class:`PosePCA`).
  The pose std is calibrated with :func:`calibrate_pose_std` so the input MPJPE is 23 ± 2 mm.
* :class:`TrackerNoise` (:mod:`gshoi.data.noise_tracker`) — what a hand tracker feeding a
  teleoperation loop does: temporally correlated jitter (AR(1)), a constant flexion bias per
  finger, wrong bone lengths, measurement noise on the reported keypoints, dropped frames and,
  given the object mesh, larger errors on the fingers the object hides from a virtual camera.
  :func:`calibrate_tracker_scale` (:mod:`gshoi.data.noise_calibrate`) scales its error
  magnitudes to a stated MPJPE.

Both draw their rigid noise in the world frame and map it back to the object frame with the
track's object pose (:mod:`gshoi.data.noise_base`); a track whose object pose is zero gets
the noise it got before the world frame existed, bit for bit.

:func:`apply_noise` applies one model (or several in turn) to a :class:`PoseTrack` and
recomputes the keypoints with the hand's forward kinematics. Every draw comes from an
explicit seed; each model's parameters serialise with ``to_dict`` for the dataset manifest
and come back with :func:`noise_from_dict`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields

from gshoi.data.noise_base import Seed, _hand_for, _openhand, _streams
from gshoi.data.noise_calibrate import (
    Calibration,
    TrackerCalibration,
    calibrate_pose_std,
    calibrate_tracker_scale,
    sample_grasp_like_poses,
)
from gshoi.data.noise_paper import PCA_FORMAT_VERSION, POSE_UNITS, PaperNoise, PosePCA, _paper
from gshoi.data.noise_tracker import (
    DEFAULT_CAMERA,
    DROP_MODES,
    Occluder,
    TrackerNoise,
    _tracker,
    ar1,
    drop_mask,
    occluded_keypoints,
    track_occlusion,
)
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError

__all__ = [
    "DEFAULT_CAMERA", "DROP_MODES", "PCA_FORMAT_VERSION", "POSE_UNITS", "Calibration", "NoiseModel",
    "Occluder", "PaperNoise", "PosePCA", "Seed", "TrackerCalibration", "TrackerNoise", "_openhand",
    "apply_noise", "ar1", "calibrate_pose_std", "calibrate_tracker_scale", "drop_mask", "noise_from_dict",
    "occluded_keypoints", "sample_grasp_like_poses", "track_occlusion",
]  # fmt: skip

NoiseModel = PaperNoise | TrackerNoise


def apply_noise(
    track: PoseTrack, model: NoiseModel | Sequence[NoiseModel], seed: Seed, *, hand=None, mesh=None
) -> PoseTrack:
    """The noisy copy of ``track`` under ``model`` (or several models, applied in order).

    ``seed``: an int, a ``numpy.random.Generator`` or a ``torch.Generator``; the same seed
    gives the same track bit for bit. Keypoints are recomputed with ``hand`` (default: the
    OpenHand of the track's side). ``mesh``: the object's mesh in its canonical frame (a
    trimesh, anything with ``vertices``/``faces``, or an :class:`Occluder`); with it tracker
    noise adds its occlusion term, without it there is none. Tracker noise adds ``extras``
    ``observed_keypoints`` [F, 21, 3], ``dropped`` [F], ``finger_bias`` [5] (rad; thumb …
    pinky) and, with a mesh, ``occluded`` [F, 21] (bool: the object hides the keypoint).
    """
    models = list(model) if isinstance(model, Sequence) else [model]
    hand = _hand_for(track, hand)
    seeds = _streams(seed, len(models))
    occluder = Occluder.of(mesh) if mesh is not None else None
    out = track
    for m, s in zip(models, seeds, strict=True):
        if isinstance(m, PaperNoise):
            out = _paper(out, m, s, hand)
        elif isinstance(m, TrackerNoise):
            occ = track_occlusion(track, m, occluder) if occluder is not None else None
            out = _tracker(out, m, s, hand, occ)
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
