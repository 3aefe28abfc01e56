"""Close a placed hand on the object in MuJoCo, with the object held still.

The actuators of the template's closing fingers ramp (smootherstep) from the pre-shape to a
target past the closed pose (``over_close`` rad more flexion; joint limits cap it), the other
fingers hold their pre-shape, and the object is pinned at its rest pose every step. A finger
stops where its contacts balance its (torque-limited) actuator, so no finger can jump
through a wall however thin: contact is resolved every 2 ms step, not at a coarse
pre-computed closing step. The settled joint angles are the grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gshoi.errors import require
from gshoi.hand.topology import FINGER_JOINTS
from sim.scene import FrameState, Scene, apply_frame
from sim.synth.place import Placement
from sim.synth.templates import GraspTemplate

PIN_MASS_FACTOR = 1e6


@dataclass
class Closed:
    q: np.ndarray  # [15, 3] settled Euler angles (rad)
    parts: set[str]  # parts touching the object at the end
    steps: int


def _ease(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * u * (u * (6 * u - 15) + 10)


def geom_parts(scene: Scene) -> dict[int, str]:
    """Hand geom id → part name, from the geoms' bodies (palm pieces belong to the wrist)."""
    from gshoi.hand.topology import MANO_JOINT_NAMES

    mujoco = require("mujoco", "sim")
    m = scene.model
    out = {}
    for g in scene.hand_geoms:
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) or ""
        part = "palm"
        for k in range(1, 16):
            if name.endswith(MANO_JOINT_NAMES[k]):
                part = MANO_JOINT_NAMES[k].split("_")[0]
        out[int(g)] = part
    return out


def touching(d, obj: set[int], parts: dict[int, str]) -> set[str]:
    """Parts with a hand–object contact within its margin in ``d`` (its last collision pass)."""
    out = set()
    for c in d.contact[: d.ncon]:
        if c.dist > c.includemargin:
            continue
        g1, g2 = int(c.geom1), int(c.geom2)
        if g1 in obj and g2 in parts:
            out.add(parts[g2])
        elif g2 in obj and g1 in parts:
            out.add(parts[g1])
    return out


def close_hand(
    scene: Scene,
    state: FrameState,
    t: GraspTemplate,
    pl: Placement,
    parts: dict[int, str],
    *,
    ramp_s: float = 0.3,
    hold_s: float = 0.1,
    margin: float = 2.0e-3,
    hold_margin: float | None = None,
    stop_at_contact: bool | None = None,
    press: float = 0.05,
    data=None,
) -> Closed:
    """Ramp the closing fingers from ``state`` (the pre-shape) with the object pinned.

    ``margin`` (m): hand contacts act this far out, because the capsules are thinner than the
    skin (a percentile of its radius): the fingers stop with the skin, not the capsule, at the
    surface. During the final ``hold_s`` the margin drops to ``hold_margin`` (default: the
    template's) so that the grasp ends pressing: a finger left short strikes the object when the
    squeeze starts, and the first pad to arrive pushes a free object out of a fingertip grasp
    before the opposing pad engages (0.5 mm: tripods on a can ejected 200 mm in the settle).

    ``stop_at_contact`` (default: the template's): a closing finger whose parts touch the object
    stops ramping there, its targets held ``press`` rad of flexion past the angles it touched at,
    so the pad stays where it landed (on the pair) instead of curling on round the part and
    turning its contact normal away from the pair's axis.
    """
    mujoco = require("mujoco", "sim")
    m = scene.model
    d = mujoco.MjData(m) if data is None else data
    apply_frame(scene, d, state, squeeze=False)
    m.jnt_range[scene.hand_jnt.ravel()] = scene.base_range.reshape(-1, 2)  # the hand's own limits
    pre = np.asarray(pl.euler_pre, np.float64)
    target = pre.copy()
    mask = t.closing_mask()
    target[mask] = np.asarray(pl.euler_closed, np.float64)[mask]
    target[mask, 2] += t.over_close
    a = scene.object_qadr
    dof = int(m.jnt_dofadr[m.body_jntadr[scene.object_body]])
    rest = d.qpos[a : a + 7].copy()
    saved_g = m.opt.gravity.copy()
    saved_margin = m.geom_margin[scene.hand_geoms].copy()
    b = scene.object_body
    saved_mass = (m.body_mass[b].copy(), m.body_inertia[b].copy())
    m.opt.gravity[:] = 0.0
    m.geom_margin[scene.hand_geoms] = margin
    # Pinned means immovable: resetting a light object's pose each step is not enough (the
    # contact solver moves it, not the finger, and the finger creeps through); heavy it is not.
    m.body_mass[b] *= PIN_MASS_FACTOR
    m.body_inertia[b] *= PIN_MASS_FACTOR
    n_ramp = max(1, round(ramp_s / m.opt.timestep))
    n_hold = round(hold_s / m.opt.timestep)
    act = scene.hand_act.ravel()
    hold_margin = t.hold_margin if hold_margin is None else hold_margin
    stop = t.stop_at_contact if stop_at_contact is None else stop_at_contact
    closing = [f for f in t.closing if f in FINGER_JOINTS]
    frozen: dict[str, np.ndarray] = {}
    obj = set(int(g) for g in scene.object_geoms)
    qadr = scene.hand_qadr.reshape(15, 3)
    try:
        for i in range(n_ramp + n_hold):
            if i == n_ramp:
                m.geom_margin[scene.hand_geoms] = hold_margin
            s = _ease((i + 1) / n_ramp)
            ctrl = pre + s * (target - pre)
            if stop:
                if len(frozen) < len(closing):
                    for f in touching(d, obj, parts) - frozen.keys():
                        if f in closing:
                            rows = np.asarray(FINGER_JOINTS[f]) - 1
                            q = d.qpos[qadr[rows]].copy()
                            q[:, 2] += press
                            frozen[f] = q
                for f, q in frozen.items():
                    ctrl[np.asarray(FINGER_JOINTS[f]) - 1] = q
            d.ctrl[act] = ctrl.ravel()
            d.qpos[a : a + 7] = rest
            d.qvel[dof : dof + 6] = 0.0
            mujoco.mj_step(m, d)
        d.qpos[a : a + 7] = rest
        d.qvel[dof : dof + 6] = 0.0
        mujoco.mj_forward(m, d)
    finally:
        m.opt.gravity[:] = saved_g
        m.geom_margin[scene.hand_geoms] = saved_margin
        m.body_mass[b], m.body_inertia[b] = saved_mass
    q = d.qpos[scene.hand_qadr.ravel()].reshape(15, 3).copy()
    return Closed(q, touching(d, obj, parts), n_ramp + n_hold)
