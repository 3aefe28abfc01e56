"""Shared pieces of the noise models: seeds, the world frame, rebuilding a noisy track.

A tracker sees the hand in the *world* frame, while a :class:`PoseTrack` stores it in the
object's frame with the object's pose per frame (``object_rot``, ``object_trans``; object →
world). The models therefore draw their rigid noise in the world frame and map it back with
the exact object pose (the virtual object's pose is known):

* a world-frame translation offset ``n`` of the wrist is ``R_oᵀ n`` in the object frame;
* a world-frame rotation ``exp(δ)`` composed about the wrist, ``R_w' = exp(δ) R_o R``, is
  ``R' = exp(R_oᵀ δ) R`` in the object frame (``R_oᵀ exp(δ) R_o = exp(R_oᵀ δ)``);
* a frame held by a frozen tracker keeps its *world* pose while the object moves on.

When the object pose is zero (a version-1 track, or a static object at the world origin) the
object frame is the world frame and none of these maps is applied, so such tracks get the
same noise, bit for bit, as before the world frame existed.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import torch

from gshoi import geometry as geo
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError

Seed = int | np.random.Generator | torch.Generator


def _streams(seed: Seed, n: int) -> list[np.random.Generator]:
    """``n`` independent generators from an int, a numpy Generator or a torch Generator.

    Child ``i`` depends only on the seed and ``i`` (``SeedSequence.spawn``), so a model that
    draws from more streams keeps the draws of the first ones.
    """
    if isinstance(seed, torch.Generator):
        seed = int(torch.randint(0, 2**62, (1,), generator=seed))
    if isinstance(seed, np.random.Generator):
        seed = int(seed.integers(0, 2**62))
    return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(n)]


def _compose_rotation(global_orient: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """axis-angle [F, 3] ∘ perturbation [F, 3] → exp(δ)·R as axis-angle (about the wrist)."""
    R = geo.axis_angle_to_matrix(torch.from_numpy(np.asarray(global_orient, dtype=np.float64)))
    D = geo.axis_angle_to_matrix(torch.from_numpy(np.asarray(delta, dtype=np.float64)))
    return geo.matrix_to_axis_angle(D @ R).numpy()


def object_pose(track: PoseTrack) -> tuple[np.ndarray | None, np.ndarray]:
    """The object's pose per frame: rotations [F, 3, 3] float64 (None when every frame's
    rotation is zero: the object frame's axes are the world's) and translations [F, 3]."""
    rot = getattr(track, "object_rot", None)
    tr = getattr(track, "object_trans", None)
    F = len(track)
    trans = np.zeros((F, 3)) if tr is None else np.asarray(tr, dtype=np.float64)
    if rot is None or not np.any(rot):
        return None, trans
    return geo.axis_angle_to_matrix(torch.from_numpy(np.asarray(rot, dtype=np.float64))).numpy(), trans


def to_object_frame(vectors: np.ndarray, R: np.ndarray | None) -> np.ndarray:
    """World-frame vectors [F, ..., 3] → the object frame (``R_oᵀ v`` per frame); as is when R is None."""
    if R is None:
        return vectors
    v = np.asarray(vectors, dtype=np.float64)
    return np.einsum("fji,f...j->f...i", R, v)


def camera_in_object_frame(camera, R: np.ndarray | None, t: np.ndarray) -> np.ndarray:
    """A world-frame point [3] in each frame's object frame → [F, 3] (``R_oᵀ (c − t_o)``)."""
    c = np.asarray(camera, dtype=np.float64)[None] - t
    return c if R is None else np.einsum("fji,fj->fi", R, c)


def hold_in_world(
    keep: np.ndarray, R: np.ndarray | None, t: np.ndarray, go: np.ndarray, trans: np.ndarray, root: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``f`` shows frame ``keep[f]``'s hand, frozen in the world while the object moves.

    go, trans: [F, 3] object-frame pose of the last good frames; root: [3] the wrist's rest
    position (the point the global rotation turns about, ``keypoints[:, 0] − trans``). The held
    hand is moved by ``M = T_f⁻¹ T_k``: ``R' = R_M R``, ``root + t' = R_M (root + t) + t_M``.
    """
    go, trans = go[keep], trans[keep]
    Ro = np.broadcast_to(np.eye(3), (len(keep), 3, 3)) if R is None else R
    Rm = np.einsum("fji,fjk->fik", Ro, Ro[keep])  # R_fᵀ R_k
    tm = np.einsum("fji,fj->fi", Ro, t[keep] - t)  # R_fᵀ (t_k − t_f)
    p = root + trans
    trans = np.einsum("fij,fj->fi", Rm, p) + tm - root
    Rh = geo.axis_angle_to_matrix(torch.from_numpy(np.asarray(go, dtype=np.float64)))
    go = geo.matrix_to_axis_angle(torch.from_numpy(Rm) @ Rh).numpy()
    return go, trans


def points_held_in_world(
    keep: np.ndarray, R: np.ndarray | None, t: np.ndarray, pts: np.ndarray
) -> np.ndarray:
    """Object-frame points [F, N, 3]: frame ``f`` shows frame ``keep[f]``'s points frozen in the world."""
    Ro = np.broadcast_to(np.eye(3), (len(keep), 3, 3)) if R is None else R
    world = np.einsum("fij,fnj->fni", Ro[keep], pts[keep]) + t[keep][:, None]
    return np.einsum("fji,fnj->fni", Ro, world - t[:, None])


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
