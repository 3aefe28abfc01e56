"""Constructed grasps: fit a hand's fingers to contact points on an object's surface.

Used by the tests, the benchmark and the docs to get grasps whose physics is known in
advance. :func:`wrap_grasp`

1. places the palm: a chosen point of the palm's skin on a chosen surface point, the palm
   facing into the object, the straight fingers along a chosen tangent;
2. alternates (a) choosing contact targets and (b) :func:`gshoi.hand.fit.fit_pose` to them,
   the palm keypoints held where step 1 put them. For (a), each finger segment's capsule
   (the simulation's own collision geometry, :func:`sim.scene.hand_geometry`) is sampled
   along its axis; at the sample nearest the object the capsule should just touch the
   surface, so the segment's distal keypoint (and proximal one, unless it is on the palm)
   is moved along the surface normal by the radius minus the signed distance there.
   Fingers away from the object are pulled onto it; fingers inside it are pushed out.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
import trimesh

from gshoi.geometry import matrix_to_axis_angle
from gshoi.hand.fit import PALM_KEYPOINTS, fit_pose
from gshoi.hand.poses import named_pose
from gshoi.hand.topology import KEYPOINT_OF_JOINT, NUM_JOINTS
from gshoi.mesh import MeshSDF
from sim.config import HandConfig
from sim.scene import HandGeometry, hand_geometry

log = logging.getLogger(__name__)

_SAMPLES = np.linspace(0.0, 1.0, 9)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def palm_contact_point(geo: HandGeometry, hand, shape=None, fraction: float = 0.5) -> np.ndarray:
    """[3] point of the palm's skin (wrist frame) at ``fraction`` of the way from the wrist to the
    centre of the four MCPs, moved out to the skin on the palm side (+y)."""
    shape_t = (
        None if shape is None else torch.as_tensor(np.asarray(shape), dtype=torch.float32).reshape(1, -1)
    )
    with torch.no_grad():
        out = hand.forward(torch.zeros(1, NUM_JOINTS, 3), None, shape_t)
    T = out.frames[0, 0].double().numpy()
    kp = out.keypoints[0].double().numpy()
    p = kp[0] + fraction * (kp[[5, 9, 13, 17]].mean(0) - kp[0])
    local = T[:3, :3].T @ (p - T[:3, 3])
    v = geo.palm_vertices
    near = np.linalg.norm((v - local)[:, [0, 2]], axis=1) < 0.012
    local[1] = float(v[near, 1].max()) if near.any() else local[1] + 0.015
    return local


def capsule_segments(
    geo: HandGeometry, frames: np.ndarray
) -> dict[int, tuple[np.ndarray, np.ndarray, float]]:
    """World capsule (a [3], b [3], radius) of each finger joint 1…15 at posed ``frames`` [16, 4, 4]."""
    out = {}
    for k, cap in geo.capsules.items():
        R, t = frames[k, :3, :3], frames[k, :3, 3]
        out[k] = (R @ cap.a + t, R @ cap.b + t, cap.radius)
    return out


def contact_targets(
    geo: HandGeometry, mesh: trimesh.Trimesh, frames: np.ndarray, keypoints: np.ndarray, fixed: set[int]
) -> np.ndarray:
    """Keypoint targets [21, 3] that bring every finger capsule into touching contact with ``mesh``."""
    caps = capsule_segments(geo, frames)
    ks = sorted(caps)
    pts = np.concatenate([caps[k][0][None] + _SAMPLES[:, None] * (caps[k][1] - caps[k][0])[None] for k in ks])
    sdf, _, normal = MeshSDF.of(mesh).closest(pts)
    sdf, normal = sdf.reshape(len(ks), -1), normal.reshape(len(ks), -1, 3)
    moves: dict[int, list[np.ndarray]] = {}
    for row, k in enumerate(ks):
        s = int(np.argmin(sdf[row]))
        delta = (caps[k][2] - sdf[row, s]) * normal[row, s]  # move that makes the capsule touch
        i = int(KEYPOINT_OF_JOINT[k])
        if i in fixed:  # the segment pivots about its proximal end: move the distal end further
            moves.setdefault(i + 1, []).append(delta / max(float(_SAMPLES[s]), 0.25))
        else:
            moves.setdefault(i, []).append(delta)
            moves.setdefault(i + 1, []).append(delta)
    target = keypoints.copy()
    for j, ds in moves.items():
        target[j] = keypoints[j] + np.mean(ds, axis=0)
    return target


def wrap_grasp(
    hand,
    mesh: trimesh.Trimesh,
    *,
    contact: np.ndarray,
    normal: np.ndarray,
    finger_dir: np.ndarray,
    shape=None,
    init_pose: str = "grasp",
    palm_fraction: float = 0.8,
    rounds: int = 8,
    fit_iterations: int = 2,
    cfg: HandConfig | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A grasp of ``mesh`` whose palm touches ``contact`` and whose fingers close round the object.

    Args:
        contact: [3] point on the surface where the palm rests.
        normal: [3] outward surface normal there (the palm faces −normal).
        finger_dir: [3] direction the straight fingers point along (made tangent).
        init_pose: named pose (:mod:`gshoi.hand.poses`) to start the fingers from.
        palm_fraction: where on the palm the contact lies, from the wrist (0) to the MCPs (1).
        rounds: target-and-fit rounds.
        fit_iterations: Levenberg-Marquardt iterations per round (the targets move between
            rounds, so each fit needs only a few).
    Returns:
        pose [16, 3] (axis-angle) and trans [3] of the hand, float32.
    """
    geo = hand_geometry(hand, shape, cfg)
    n = _unit(normal)
    x = _unit(np.asarray(finger_dir, np.float64) - np.dot(finger_dir, n) * n)
    y = -n
    R = np.stack([x, y, np.cross(x, y)], 1)  # wrist frame columns in the world
    shape_t = (
        None if shape is None else torch.as_tensor(np.asarray(shape), dtype=torch.float32).reshape(1, -1)
    )
    with torch.no_grad():
        rest = hand.forward(torch.zeros(1, NUM_JOINTS, 3), None, shape_t)
    A0 = rest.frames[0, 0, :3, :3].double().numpy()  # wrist frame of the zero pose
    wrist = np.asarray(contact, np.float64) - R @ palm_contact_point(geo, hand, shape, palm_fraction)
    # Back the palm off along the normal until its skin no longer enters the object.
    for _ in range(3):
        sdf = MeshSDF.of(mesh).distance(geo.palm_vertices @ R.T + wrist)
        if sdf.min() >= -1e-4:
            break
        wrist = wrist + (1e-4 - sdf.min()) * n
    pose = named_pose(hand, init_pose, matrix_to_axis_angle(torch.as_tensor(R @ A0.T)).float()).float()
    trans = torch.as_tensor(wrist - rest.keypoints[0, 0].double().numpy(), dtype=torch.float32)
    palm = list(PALM_KEYPOINTS)
    with torch.no_grad():
        out = hand.forward(pose[None], trans[None], shape_t)
    palm_targets = out.keypoints[0, palm].double().numpy()
    for r in range(rounds):
        kp = out.keypoints[0].double().numpy()
        target = contact_targets(geo, mesh, out.frames[0].double().numpy(), kp, set(palm))
        target[palm] = palm_targets
        res = fit_pose(
            hand,
            torch.as_tensor(target, dtype=torch.float32)[None],
            shape=None if shape_t is None else shape_t[0],
            init_pose=pose[None],
            init_trans=trans[None],
            iterations=fit_iterations,
        )
        pose, trans = res.pose[0].float(), res.trans[0].float()
        with torch.no_grad():
            out = hand.forward(pose[None], trans[None], shape_t)
        log.debug(
            "wrap round %d: target error %.2f mm (%d LM iterations)",
            r,
            float(res.keypoint_error[0]) * 1e3,
            res.iterations,
        )
    return pose.detach(), trans.detach()


_APPROACH = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0)}


def side_grasp(
    hand, mesh: trimesh.Trimesh, *, approach: str = "+x", height: float = 0.5, **kwargs
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`wrap_grasp` from one side of an upright object (z up): the palm on the object's
    outermost point along ``approach`` (±x, ±y) at ``height`` (fraction of the object's height),
    the fingers horizontal and the thumb up."""
    from gshoi.errors import GshoiError

    if approach not in _APPROACH:
        raise GshoiError(f"approach must be one of {sorted(_APPROACH)}, got {approach!r}")
    n = np.array(_APPROACH[approach])
    lo, hi = mesh.bounds
    far = 0.5 * (lo + hi) + 10.0 * float(np.linalg.norm(hi - lo)) * n
    far[2] = lo[2] + height * (hi[2] - lo[2])
    contact = MeshSDF.of(mesh).closest(far[None])[1][0]
    up = np.array([0.0, 0.0, 1.0])
    finger_dir = np.cross(up, n) if hand.side == "right" else np.cross(n, up)
    return wrap_grasp(hand, mesh, contact=contact, normal=n, finger_dir=finger_dir, **kwargs)
