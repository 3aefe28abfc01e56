"""Lift-and-move in MuJoCo: the hand carries the object it grasped, the object free under gravity.

The wrist follows a min-jerk path from the grasp pose to one lifted by ``lift`` metres (world
+z) and turned by up to ``max_rot`` about a random axis through the wrist; the fingers hold
the grasp with the scene's squeeze.

The simulation runs in the hand's frame: the palm stays put and the object feels gravity
turned into that frame minus the wrist's acceleration, g_sim(t) = R(t)ᵀ (g − a(t)).
Moving the palm itself (a mocap body) would be wrong: MuJoCo gives a mocap body no velocity,
so friction would see an object carried upwards as slipping on still fingers and brake it.
The rotation's own pseudo-forces (centrifugal, Euler) are left out: at the peak angular
acceleration of a 30° min-jerk turn in 1.2 s (about 2 rad/s²) they are ~0.1 m/s² five
centimetres from the wrist, about 1 % of gravity.

Every 1/fps the object's pose (mapped to the world) and the wrist's pose in the object frame
are sampled; ``drift_mm``, how far the object's centre of mass moved in the hand, is the
figure a sequence is kept by.
"""

from __future__ import annotations

import math

import numpy as np

from gshoi.errors import require
from sim.scene import FrameState, Scene, apply_frame


def min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u)


def min_jerk_acc(u: float) -> float:
    """d²/du² of :func:`min_jerk` (0 outside [0, 1])."""
    if not 0.0 <= u <= 1.0:
        return 0.0
    return 60 * u - 180 * u * u + 120 * u**3


def _rot(axis: np.ndarray, ang: float) -> np.ndarray:
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K


def lift_and_move(
    scene: Scene,
    state: FrameState,
    rng: np.random.Generator,
    *,
    frames: int,
    fps: float,
    lift: tuple[float, float] = (0.10, 0.15),
    max_rot: float = math.radians(30.0),
    settle_s: float = 0.3,
) -> dict:
    """Simulate the move from the grasp ``state`` (the palm at the grasp's wrist pose G).

    Returns per frame f the object's pose in the sim frame S_f (``sim_R [F,3,3]``, ``sim_t [F,3]``)
    and the hand's motion M_f, sim frame → world (``move_R``, ``move_t``), plus ``drift_mm``,
    ``lift_mm``, ``rot_deg`` and ``finite``. The track takes the object's world pose as
    M_f · S_0⁻¹ · S_f and the hand in the object frame as S_f⁻¹ · S_0 · G, so that both continue
    the hold (object at identity, hand at G) without a jump when the squeeze has settled the
    object by a millimetre or two.
    """
    mujoco = require("mujoco", "sim")
    m = scene.model
    d = mujoco.MjData(m)
    apply_frame(scene, d, state)
    g_saved = m.opt.gravity.copy()
    g_world = np.array([0.0, 0.0, -scene.config.stability.gravity])
    m.opt.gravity[:] = 0.0
    for _ in range(max(1, round(settle_s / m.opt.timestep))):
        mujoco.mj_step(m, d)
    pw = d.mocap_pos[scene.palm_mocap].copy()  # the pivot: the wrist, fixed in the sim frame
    Rw = np.zeros(9)
    mujoco.mju_quat2Mat(Rw, d.mocap_quat[scene.palm_mocap])
    Rw = Rw.reshape(3, 3)
    dz = float(rng.uniform(*lift))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = float(rng.uniform(-max_rot, max_rot))
    T = frames / fps
    dt = m.opt.timestep
    steps_per = max(1, round(1.0 / (fps * dt)))
    com = m.body_ipos[scene.object_body].copy()
    sim_R, sim_t, move_R, move_t, com_h = [], [], [], [], []
    finite = True
    try:
        for f in range(frames):
            for s in range(steps_per):
                u = (f * steps_per + s + 1) * dt / T
                R = _rot(axis, ang * float(min_jerk(np.array(u))))
                a = np.array([0.0, 0.0, dz * min_jerk_acc(u) / (T * T)])
                m.opt.gravity[:] = R.T @ (g_world - a)
                mujoco.mj_step(m, d)
            if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
                finite = False
                break
            u = (f + 1) * steps_per * dt / T
            R = _rot(axis, ang * float(min_jerk(np.array(u))))
            lift_t = np.array([0.0, 0.0, dz * float(min_jerk(np.array(u)))])
            Ro_s = d.xmat[scene.object_body].reshape(3, 3).copy()  # object in the sim frame
            to_s = d.xpos[scene.object_body].copy()
            sim_R.append(Ro_s)
            sim_t.append(to_s)
            move_R.append(R)  # sim frame → world: rotate about the wrist, then lift
            move_t.append(pw - R @ pw + lift_t)
            com_h.append(Rw.T @ (Ro_s @ com + to_s - pw))
    finally:
        m.opt.gravity[:] = g_saved
    if not finite or not sim_R:
        return {"finite": False, "drift_mm": math.inf}
    com_h = np.stack(com_h)
    return {
        "finite": True,
        "sim_R": np.stack(sim_R),
        "sim_t": np.stack(sim_t),
        "move_R": np.stack(move_R),
        "move_t": np.stack(move_t),
        "drift_mm": float(np.linalg.norm(com_h - com_h[0], axis=1).max()) * 1e3,
        "lift_mm": 1e3 * dz,
        "rot_deg": math.degrees(abs(ang)),
    }
