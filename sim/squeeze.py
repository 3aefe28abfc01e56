"""The grip a holding hand applies: actuator targets past the frame's pose.

Position-controlled fingers only press when their targets lie past the pose they are held at.
Two ways to set that offset (``HandConfig.squeeze``):

* ``"flexion"``: every flexion target ``squeeze_rad`` further closed (the protocol before
  benchmark v2). Simple, but a fingertip pad resting on a surface is not pushed along the
  surface normal: curling every joint of a finger drags the pad across the surface towards the
  palm, and a pinch or tripod squeezes its object out sideways.
* ``"contact"`` (after DexGraspNet's evaluation, which moves the target joint angles so that the
  contact points go into the object): each finger that touches the object, or comes within
  ``squeeze_reach_mm`` of it, gets the joint torque that would press its contact points along
  their normals with ``squeeze_force_n`` in all, ``tau = J^T (f n)``, turned into a target
  offset by the actuators' gains, ``dq = tau / kp``. A blocked finger then pushes its pads
  straight into the object (no tangential drag); a free one moves its pads towards the surface.
  Fingers with no contact in reach hold their pose, and so does the palm (a mocap body).

:func:`squeeze_offsets` works on any scene and frame: the ground truth's and a denoiser's.
"""

from __future__ import annotations

import numpy as np

from gshoi.errors import GshoiError, require
from gshoi.hand.topology import FINGER_JOINTS, FINGERS

SQUEEZE_MODES = ("flexion", "contact")
#: MANO joints 1…15 per finger, in the scene's joint order (rows of ``Scene.hand_qadr``: joint k
#: is row k − 1).
FINGER_ROWS: dict[str, tuple[int, ...]] = {f: tuple(k - 1 for k in FINGER_JOINTS[f]) for f in FINGERS}
#: The finger of each joint row.
FINGER_OF_ROW: dict[int, str] = {r: f for f, rows in FINGER_ROWS.items() for r in rows}


def check_mode(mode: str) -> str:
    if mode not in SQUEEZE_MODES:
        raise GshoiError(
            f"hand.squeeze must be one of {SQUEEZE_MODES}, got {mode!r} (set it in the sim config)"
        )
    return mode


def _row_of_body(scene) -> dict[int, int]:
    """Body id → joint row (0…14) for the finger bodies (each body carries one joint's 3 hinges)."""
    m = scene.model
    return {int(m.jnt_bodyid[scene.hand_jnt[r, 0]]): r for r in range(15)}


def squeeze_offsets(scene, data, q: np.ndarray) -> np.ndarray:
    """[15, 3] target offsets (rad) past ``q`` [15, 3] for the squeeze mode of ``scene`` (a
    :class:`sim.scene.Scene`, not imported here: sim.scene imports this module).

    ``data`` must hold the frame (hand at ``q``, object at rest) after ``mj_forward``; under
    ``"contact"`` it is left after a collision pass with the hand geoms' margins restored.
    """
    h = scene.config.hand
    out = np.zeros((15, 3), np.float64)
    if check_mode(h.squeeze) == "flexion":
        out[:, 2] = h.squeeze_rad
        return out
    mujoco = require("mujoco", "sim")
    m = scene.model
    hand_geoms = scene.hand_geoms
    saved = m.geom_margin[hand_geoms].copy()
    reach = 1e-3 * h.squeeze_reach_mm
    try:
        m.geom_margin[hand_geoms] = np.maximum(saved, reach)
        mujoco.mj_collision(m, data)
        contacts = _finger_contacts(scene, data, reach)
    finally:
        m.geom_margin[hand_geoms] = saved
    if not contacts:
        return out
    rows = _row_of_body(scene)
    dof = m.jnt_dofadr[scene.hand_jnt]  # [15, 3]
    jacp = np.zeros((3, m.nv))
    taus: dict[str, list[np.ndarray]] = {}
    normals: dict[str, list[np.ndarray]] = {}
    for body, point, normal in contacts:
        finger = "palm" if body not in rows else FINGER_OF_ROW[rows[body]]
        normals.setdefault(finger, []).append(normal)
        if finger == "palm":
            continue
        mujoco.mj_jac(m, data, jacp, None, point, body)
        taus.setdefault(finger, []).append((jacp.T @ normal)[dof])  # [15, 3] torques per newton
    if not taus:
        return out
    fingers = sorted(taus)
    force = balanced_forces(
        np.array([np.mean(normals[f], axis=0) for f in fingers]),
        np.array(normals.get("palm", np.zeros((0, 3)))),
        h.squeeze_force_n,
    )
    kp = m.actuator_gainprm[scene.hand_act, 0]  # [15, 3]
    for f, finger in zip(force, fingers, strict=True):
        r = list(FINGER_ROWS[finger])
        out[r] = f * np.mean(taus[finger], axis=0)[r] / kp[r]
    cap = h.squeeze_max_rad
    return np.clip(out, -cap, cap)


def balanced_forces(normals: np.ndarray, palm: np.ndarray, per_finger: float) -> np.ndarray:
    """[k] finger forces (N) along ``normals`` [k, 3] that push the object as little as possible.

    The fingers press ``per_finger`` newtons each on average, none less than a quarter of
    it, and the mix is the one whose net force on the object, with the palm's contacts
    (``palm`` [p, 3] normals, which push back as hard as needed but never pull) taking their
    share, is least: a thumb opposing two fingers presses as hard as both, so that the squeeze
    alone does not shove the object into the fingers.
    """
    from scipy.optimize import nnls

    k, p = len(normals), len(palm)
    lo = 0.25 * per_finger
    w, eq = 10.0, 0.3  # weights of the mean-force row and of the pull towards equal shares
    A = np.zeros((4 + k, k + p))
    b = np.zeros(4 + k)
    A[:3, :k] = normals.T
    A[:3, k:] = palm.T
    b[:3] = -lo * normals.sum(0)
    A[3, :k] = w
    b[3] = w * k * (per_finger - lo)
    A[4:, :k] = eq * np.eye(k)  # among equally good mixes (two parallel fingers), equal shares
    b[4:] = eq * (per_finger - lo)
    g, _ = nnls(A, b)
    return lo + g[:k]


def _finger_contacts(scene, data, reach: float) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(hand body, point [3], unit normal hand → object [3]) of each hand–object contact in reach."""
    m = scene.model
    obj = set(int(g) for g in scene.object_geoms)
    out = []
    for c in data.contact[: data.ncon]:
        if c.dist > reach:
            continue
        g1, g2 = int(c.geom1), int(c.geom2)
        if g1 in obj:
            hand, sign = g2, -1.0  # the frame's normal points from geom1 to geom2
        elif g2 in obj:
            hand, sign = g1, 1.0
        else:
            continue
        body = int(m.geom_bodyid[hand])  # not a finger body: the palm (mocap), which cannot squeeze
        n = sign * np.asarray(c.frame[:3], np.float64)
        out.append((body, np.asarray(c.pos, np.float64).copy(), n))
    return out
