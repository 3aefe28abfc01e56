"""The paper's metrics on one sequence: penetration, MPJPE, contact maps, volume, jitter, images.

Every function takes plain arrays so it can be tested against analytic geometry; the
composition over a sequence is :func:`sequence_metrics`. Conventions (see docs/evaluate.md):

* SDF: signed distance to the watertight GT mesh, **negative inside** (libigl, pseudonormal
  sign). A hand Gaussian's penetration depth is ``max(0, -sdf)`` at its centre.
* PD is **pooled** over every (frame, Gaussian) pair of the sequence, not a mean of per-frame
  means: ``pd_mean_mm`` = mean depth over the pairs that lie inside (0 if none), the paper's
  definition; ``pd_all_mm`` = mean over all pairs, outside ones counting 0 (GeneOH's code);
  ``pd_max_mm`` = the deepest pair.
* Contact map: Gaussian i is in contact if ``sdf < tau`` (4 mm) at any frame; the scores
  are on the positive (contact) class, and 1 when both maps are empty.
* ``mpjpe_mm``: mean over frames and the 21 keypoints of the Euclidean error;
  ``mpjpe_mm_<phase>`` (when the GT track labels its frames, format version 2): the same over
  the frames of one phase (approach, close, hold, move, release; unknown frames, -1, in none).
* ``jitter_mps2``: mean over frames 1…F-2 and keypoints of ``|k[t+1] - 2k[t] + k[t-1]|·fps²``.
* ``iv_cm3``: voxel centres (pitch stated) inside both the posed hand skin and the object
  mesh (winding number > 0.5), averaged over evenly spaced frames.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from gshoi.errors import GshoiError, ShapeError
from gshoi.mesh import signed_distance, winding_number

__all__ = [
    "MetricConfig",
    "Reference",
    "contact_map",
    "contact_scores",
    "evenly_spaced",
    "hand_points",
    "intersection_volume",
    "jitter",
    "mpjpe",
    "mpjpe_per_phase",
    "penetration_depth",
    "prepare_reference",
    "sequence_metrics",
    "voxel_grid",
]

log = logging.getLogger(__name__)


@dataclass
class MetricConfig:
    """Parameters of :func:`sequence_metrics` (all recorded in the evaluation report)."""

    contact_mm: float = 4.0  # tau of the contact map
    iv_pitch_mm: float = 2.0  # voxel pitch of the intersection volume
    iv_frames: int = 4  # evenly spaced frames (always including the last) for iv_cm3
    render: bool = True  # compute psnr/ssim
    views: int = 4  # cameras around the object, 30° elevation, evenly spaced azimuths
    size: int = 128  # square image size (px)
    render_frames: int = 2  # evenly spaced frames (always including the last) rendered
    fov_deg: float = 40.0
    elevation_deg: float = 30.0
    background: tuple[float, float, float] = (1.0, 1.0, 1.0)
    psnr_cap_db: float = 100.0  # identical images would be +inf dB

    def to_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------------------------- geometry
def penetration_depth(sdf: np.ndarray) -> dict[str, float]:
    """PD from SDF values [F, N] (metres, negative inside) → pd_mean_mm, pd_all_mm, pd_max_mm.

    Pooled over all (frame, point) pairs: pd_mean over the inside pairs (0 if none),
    pd_all over every pair with outside ones counting 0, pd_max the deepest pair.
    """
    depth = np.clip(-np.asarray(sdf, dtype=np.float64), 0.0, None)
    if depth.size == 0:
        raise ShapeError("penetration_depth needs at least one SDF value")
    inside = depth > 0
    return {
        "pd_mean_mm": 1e3 * float(depth[inside].mean()) if inside.any() else 0.0,
        "pd_all_mm": 1e3 * float(depth.mean()),
        "pd_max_mm": 1e3 * float(depth.max()),
        "pd_inside_frac": float(inside.mean()),
    }


def mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-joint position error (mm) of keypoints pred, gt [F, 21, 3] (metres)."""
    p, g = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape or p.ndim != 3 or p.shape[-1] != 3:
        raise ShapeError(f"mpjpe needs two [F, J, 3] arrays of one shape, got {p.shape} and {g.shape}")
    return 1e3 * float(np.linalg.norm(p - g, axis=-1).mean())


def mpjpe_per_phase(pred: np.ndarray, gt: np.ndarray, phase: np.ndarray | None) -> dict[str, float]:
    """MPJPE (mm) over the frames of each phase present: ``{"hold": 10.0, ...}`` in
    :data:`gshoi.data.track.PHASES` order. pred, gt [F, 21, 3] (metres); phase [F] codes (-1:
    unknown, left out) or None (no labels: an empty dict)."""
    from gshoi.data.track import PHASES

    if phase is None:
        return {}
    code = np.asarray(phase)
    if code.shape != (len(pred),):
        raise ShapeError(f"phase labels must be [F] = [{len(pred)}], got {code.shape}")
    p, g = np.asarray(pred), np.asarray(gt)
    return {name: mpjpe(p[code == i], g[code == i]) for i, name in enumerate(PHASES) if (code == i).any()}


def contact_map(sdf: np.ndarray, tau: float = 4e-3) -> np.ndarray:
    """Per point [N] bool: SDF [F, N] below ``tau`` (metres) at any frame."""
    return (np.asarray(sdf) < tau).any(axis=0)


def contact_scores(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """IoU, F1 (positive class) and accuracy of a boolean contact map against GT [N]."""
    p, g = np.asarray(pred, dtype=bool), np.asarray(gt, dtype=bool)
    if p.shape != g.shape:
        raise ShapeError(f"contact maps differ in shape: {p.shape} vs {g.shape}")
    tp = int((p & g).sum())
    fp = int((p & ~g).sum())
    fn = int((~p & g).sum())
    union = tp + fp + fn
    return {
        "contact_iou": 1.0 if union == 0 else tp / union,
        "contact_f1": 1.0 if union == 0 else 2 * tp / (2 * tp + fp + fn),
        "contact_acc": float((p == g).mean()) if p.size else 1.0,
    }


def jitter(keypoints: np.ndarray, fps: float) -> float:
    """Mean keypoint acceleration magnitude (m/s²) of keypoints [F, J, 3]; NaN for F < 3."""
    k = np.asarray(keypoints, dtype=np.float64)
    if k.ndim != 3 or k.shape[-1] != 3:
        raise ShapeError(f"jitter needs keypoints [F, J, 3], got {k.shape}")
    if len(k) < 3:
        return math.nan
    acc = (k[2:] - 2 * k[1:-1] + k[:-2]) * float(fps) ** 2
    return float(np.linalg.norm(acc, axis=-1).mean())


def voxel_grid(lo: np.ndarray, hi: np.ndarray, pitch: float) -> np.ndarray:
    """Voxel centres [N, 3] in [lo, hi] of a grid of ``pitch`` anchored at the origin."""
    i0 = np.ceil(np.asarray(lo) / pitch - 0.5).astype(np.int64)
    i1 = np.floor(np.asarray(hi) / pitch - 0.5).astype(np.int64)
    axes = [(np.arange(a, b + 1) + 0.5) * pitch for a, b in zip(i0, i1, strict=True)]
    if any(len(a) == 0 for a in axes):
        return np.zeros((0, 3))
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def intersection_volume(
    a_vertices: np.ndarray, a_faces: np.ndarray, b_vertices: np.ndarray, b_faces: np.ndarray, pitch: float
) -> float:
    """Volume (m³) inside both closed meshes: voxel centres at ``pitch`` (m) with winding > 0.5 in each.

    Only the overlap of the bounding boxes is voxelised; mesh a (the hand: small) is tested
    first and mesh b only at the points inside a.
    """
    if not pitch > 0:
        raise GshoiError(f"intersection volume pitch must be positive, got {pitch}")
    av, bv = np.asarray(a_vertices, np.float64), np.asarray(b_vertices, np.float64)
    lo, hi = np.maximum(av.min(0), bv.min(0)), np.minimum(av.max(0), bv.max(0))
    if np.any(hi <= lo):
        return 0.0
    pts = voxel_grid(lo, hi, pitch)
    if len(pts) == 0:
        return 0.0
    pts = pts[winding_number(av, a_faces, pts) > 0.5]
    if len(pts) == 0:
        return 0.0
    return float((winding_number(bv, b_faces, pts) > 0.5).sum()) * pitch**3


def evenly_spaced(n: int, k: int) -> list[int]:
    """k frame indices of n, a step n/k apart, ending with the last frame (all if k ≥ n).

    e.g. n = 40: k = 1 → [39]; k = 2 → [19, 39]; k = 4 → [9, 19, 29, 39].
    """
    if n <= 0:
        raise GshoiError("the track has no frames")
    if k >= n:
        return list(range(n))
    k = max(1, int(k))
    return sorted({n - 1 - round(i * n / k) for i in range(k)})


# ---------------------------------------------------------------------------------------- sequence
def _check_track(track, hand_gaussians) -> None:
    hand = hand_gaussians.hand
    if track.hand_model not in ("openhand", "builtin", ""):
        raise GshoiError(
            f"track of object {track.object_id!r} uses hand model {track.hand_model!r}; evaluation "
            "poses the built-in OpenHand's Gaussians, so convert the track to OpenHand first"
        )
    if track.side != hand.side:
        raise GshoiError(f"track is a {track.side} hand but the hand Gaussians are {hand.side}")
    if len(track.shape) != hand.shape_dim:
        raise GshoiError(f"track shape has {len(track.shape)} values; {hand.name} takes {hand.shape_dim}")


def hand_points(track, hand_gaussians) -> np.ndarray:
    """Posed hand Gaussian centres [F, N, 3] of a track (object frame, metres).

    The same centres as ``hand_gaussians.posed(...).means`` (linear blend skinning of the
    canonical centres), without the surfel rotations that PD and contact do not need.
    """
    _check_track(track, hand_gaussians)
    with torch.no_grad():
        pose = track.pose.float()
        trans = torch.from_numpy(track.trans).float()
        shape = torch.from_numpy(track.shape).float()
        T = hand_gaussians.hand.forward(pose, trans, shape).transforms  # [F, 16, 4, 4]
        p = hand_gaussians.canonical(shape).means.reshape(-1, 3).to(T)  # [N, 3]
        A = torch.einsum("nj,fjmk->fnmk", hand_gaussians.weights.to(T), T)  # [F, N, 4, 4]
        means = torch.einsum("fnij,nj->fni", A[..., :3, :3], p) + A[..., :3, 3]
        return means.double().numpy()


def _iv_cm3(track, hand, mesh_v, mesh_f, frames: list[int], pitch: float) -> float:
    with torch.no_grad():
        out = hand.forward(
            track.pose[frames].float(),
            torch.from_numpy(track.trans[frames]).float(),
            torch.from_numpy(track.shape).float().expand(len(frames), -1),
            with_vertices=True,
        )
    faces = np.asarray(hand.faces, dtype=np.int64)
    vols = [intersection_volume(v, faces, mesh_v, mesh_f, pitch) for v in out.vertices.double().numpy()]
    return 1e6 * float(np.mean(vols))


@dataclass
class Reference:
    """What the GT track of a sequence contributes to every method's metrics (computed once)."""

    contact: np.ndarray  # [N] bool GT contact map
    frames: list[int]  # rendered frames
    cameras: object | None = None  # gshoi.render.camera.Cameras
    images: np.ndarray | None = None  # [K, V, H, W, 3] GT renders
    extra: dict = field(default_factory=dict)


def prepare_reference(gt, mesh, gaussians, hand_gaussians, config: MetricConfig | None = None) -> Reference:
    """The GT contact map and (with ``config.render``) the GT renders of a sequence."""
    cfg = config or MetricConfig()
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    pts = hand_points(gt, hand_gaussians)
    sdf = signed_distance(pts.reshape(-1, 3), V, F).reshape(pts.shape[:2])
    ref = Reference(
        contact=contact_map(sdf, 1e-3 * cfg.contact_mm), frames=evenly_spaced(len(gt), cfg.render_frames)
    )
    ref.extra["sdf"] = sdf
    if cfg.render:
        from gshoi.eval.image_metrics import render_views, sequence_cameras

        ref.cameras = sequence_cameras(mesh, pts[ref.frames], cfg)
        ref.images = render_views(gt, ref.frames, gaussians, hand_gaussians, ref.cameras, cfg)
    return ref


def sequence_metrics(
    track,
    gt,
    mesh,
    gaussians,
    hand_gaussians,
    *,
    config: MetricConfig | None = None,
    reference: Reference | None = None,
) -> dict[str, float]:
    """Every metric of ``track`` against its GT track ``gt`` on one object.

    track, gt: PoseTracks of equal length; mesh: the watertight GT mesh (trimesh);
    gaussians: the object's Gaussians (only needed for psnr/ssim); hand_gaussians:
    :class:`gshoi.gaussians.hand.HandGaussians`; reference: :func:`prepare_reference` of
    ``gt`` (pass it to reuse the GT renders across methods).
    """
    cfg = config or MetricConfig()
    if len(track) != len(gt):
        raise GshoiError(f"track has {len(track)} frames but its GT track has {len(gt)}")
    ref = reference if reference is not None else prepare_reference(gt, mesh, gaussians, hand_gaussians, cfg)
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    # The GT's own row (or any identical track) reuses the reference's SDF and renders.
    same = all(
        np.array_equal(getattr(track, k), getattr(gt, k))
        for k in ("global_orient", "finger_pose", "trans", "shape")
    )
    if same and "sdf" in ref.extra:
        sdf = ref.extra["sdf"]
    else:
        pts = hand_points(track, hand_gaussians)
        sdf = signed_distance(pts.reshape(-1, 3), V, F).reshape(pts.shape[:2])
    out: dict[str, float] = {}
    out.update(penetration_depth(sdf))
    out["mpjpe_mm"] = mpjpe(track.keypoints, gt.keypoints)
    for name, v in mpjpe_per_phase(track.keypoints, gt.keypoints, getattr(gt, "phase", None)).items():
        out[f"mpjpe_mm_{name}"] = v
    out.update(contact_scores(contact_map(sdf, 1e-3 * cfg.contact_mm), ref.contact))
    iv_frames = evenly_spaced(len(track), cfg.iv_frames)
    out["iv_cm3"] = _iv_cm3(track, hand_gaussians.hand, V, F, iv_frames, 1e-3 * cfg.iv_pitch_mm)
    out["jitter_mps2"] = jitter(track.keypoints, track.fps)
    out["jitter"] = out["jitter_mps2"]
    if cfg.render and ref.images is not None:
        from gshoi.eval.image_metrics import psnr, render_views, ssim

        imgs = (
            ref.images
            if same
            else render_views(track, ref.frames, gaussians, hand_gaussians, ref.cameras, cfg)
        )
        flat, flat_ref = imgs.reshape(-1, *imgs.shape[-3:]), ref.images.reshape(-1, *imgs.shape[-3:])
        out["psnr"] = float(
            np.mean([psnr(a, b, cap_db=cfg.psnr_cap_db) for a, b in zip(flat, flat_ref, strict=True)])
        )
        out["ssim"] = float(np.mean([ssim(a, b) for a, b in zip(flat, flat_ref, strict=True)]))
    return out
