"""Cheap collision checks of hand poses against the object with MuJoCo's hand hull (no stepping)."""

from __future__ import annotations

import numpy as np

from gshoi.errors import require
from sim.scene import Scene, _quat


class HullCollider:
    """``collide(euler [K,15,3], global_orient [K,3], trans [K,3]) -> (penetration [K], lowest z [K])``.

    One ``mj_forward`` per pose with the object at rest: the deepest hand–object contact (m,
    0 when none) and the lowest point of the finger capsules (m). Assumes the hand's rest wrist
    is the origin of its frame (OpenHand and MANO-compatible hands posed by
    ``forward(pose, trans)``; :func:`sim.synth.synthesize.check_hand` verifies it).
    """

    def __init__(self, scene: Scene) -> None:
        self.mujoco = require("mujoco", "sim")
        self.scene = scene
        self.data = self.mujoco.MjData(scene.model)
        m = scene.model
        self.caps = np.array(
            [g for g in scene.hand_geoms if m.geom_type[g] == self.mujoco.mjtGeom.mjGEOM_CAPSULE], np.int64
        )
        self.is_obj = np.zeros(m.ngeom, bool)
        self.is_obj[scene.object_geoms] = True
        self.is_hand = np.zeros(m.ngeom, bool)
        self.is_hand[scene.hand_geoms] = True

    def __call__(self, euler, global_orient, trans) -> tuple[np.ndarray, np.ndarray]:
        import torch

        from gshoi.geometry import axis_angle_to_matrix

        mj, m, d, sc = self.mujoco, self.scene.model, self.data, self.scene
        R = axis_angle_to_matrix(torch.as_tensor(np.asarray(global_orient, np.float64))).numpy()
        K = len(R)
        pen, low = np.zeros(K), np.zeros(K)
        a = sc.object_qadr
        for k in range(K):
            mj.mj_resetData(m, d)
            d.mocap_pos[sc.palm_mocap] = trans[k]
            d.mocap_quat[sc.palm_mocap] = _quat(R[k])
            d.qpos[sc.hand_qadr.ravel()] = np.asarray(euler[k], np.float64).ravel()
            d.qpos[a : a + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
            mj.mj_kinematics(m, d)
            mj.mj_collision(m, d)
            if d.ncon:
                g, dist = d.contact.geom[: d.ncon], d.contact.dist[: d.ncon]
                o, h = self.is_obj[g], self.is_hand[g]
                ho = (o[:, 0] & h[:, 1]) | (o[:, 1] & h[:, 0])
                pen[k] = max(0.0, -float(dist[ho].min())) if ho.any() else 0.0
            z = d.geom_xpos[self.caps, 2]
            axis_z = np.abs(d.geom_xmat[self.caps].reshape(-1, 3, 3)[:, 2, 2])
            low[k] = float((z - axis_z * m.geom_size[self.caps, 1] - m.geom_size[self.caps, 0]).min())
        return pen, low
