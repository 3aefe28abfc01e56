"""Place a template on an antipodal pair: the hand's wrist pose and its pre-shape.

Two modes (:class:`~sim.synth.templates.GraspTemplate.mode`):

* **antipodal** (fingertip kinds): the pre-shape is the closed pose scaled towards open until
  the thumb-to-opposing-pad aperture clears the pair's width; the wrist maps the pre-shape's
  thumb→pad axis onto p1→p2 with their midpoints together, and the spin about that axis is
  sampled;
* **wrap** (power, hook): the palm faces p1 along −n1, the fingers run across the local part
  axis (the direction nearby normals vary least along) so they curl round its section; the
  direction (±) and a tilt are sampled, and each candidate is backed off along n1 until it
  clears (the palm is not flat).

Every candidate is checked with the collision hull of the hand in MuJoCo (``collide``, one
``mj_forward`` each, microseconds) before any simulation: no penetration of the object
beyond ``max_pen``, nothing under the table, the palm not facing up from below.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from gshoi.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from gshoi.hand.poses import named_euler
from gshoi.mesh import MeshSDF
from sim.synth.pairs import Pairs
from sim.synth.templates import GraspTemplate

#: Antipodal pads: each pad keypoint's nearest surface normal within this angle (deg) of its
#: pair point's normal, and the keypoint at most this far (m) from the surface (the pad's
#: skin is about 7 mm thick over the keypoint).
PAD_FACE_DEG = 45.0
PAD_FACE_DIST = 0.015
#: collide(euler [K,15,3], global_orient [K,3], trans [K,3]) -> (penetration [K] m, lowest z [K] m)
Collide = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class Placement:
    """A placed template: the pre-shape at the wrist pose, everything in the object frame."""

    euler_pre: torch.Tensor  # [15, 3] rad
    euler_closed: torch.Tensor  # [15, 3]
    global_orient: torch.Tensor  # [3]
    trans: torch.Tensor  # [3]
    palm_normal: np.ndarray  # [3] world direction the palm faces
    stats: dict


def _rot_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation [3, 3] taking unit u to unit v."""
    axis = np.cross(u, v)
    s, c = float(np.linalg.norm(axis)), float(np.dot(u, v))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(u, [1.0, 0, 0] if abs(u[0]) < 0.9 else [0, 1.0, 0])
        axis, ang = perp / np.linalg.norm(perp), math.pi
    else:
        axis, ang = axis / s, math.atan2(s, c)
    return axis_angle_to_matrix(torch.as_tensor(axis * ang)[None])[0].numpy()


def _rodrigues(axis: np.ndarray, ang: np.ndarray) -> np.ndarray:
    """[K, 3, 3] rotations by ``ang`` [K] about unit ``axis`` [3]."""
    return axis_angle_to_matrix(torch.as_tensor(axis[None] * ang[:, None])).numpy()


class Placer:
    """Per (hand, shape, object) state: surface samples for part axes, the hand's forward pass."""

    def __init__(self, hand, mesh, shape: torch.Tensor, collide: Collide) -> None:
        import trimesh

        self.hand, self.shape, self.collide = hand, shape.double(), collide
        self.side = getattr(hand, "side", "right")
        pts, fid = trimesh.sample.sample_surface(mesh, 4000, seed=0)
        self.samples, self.sample_normals = np.asarray(pts), np.asarray(mesh.face_normals[fid])
        self.sdf = MeshSDF.of(mesh)
        self.last_reject = ""
        fist = named_euler("fist", torch.float64)
        if self.side == "left":
            fist[:, :2] = -fist[:, :2]
        self._fist_kp = self.keypoints(fist[None])[0]

    def keypoints(self, euler: torch.Tensor) -> np.ndarray:
        """[B, 21, 3] wrist-frame keypoints of Euler poses [B, 15, 3] (identity wrist, no translation)."""
        pose = self.hand.euler_to_pose(euler, torch.zeros(len(euler), 3, dtype=torch.float64))
        with torch.no_grad():
            return self.hand.forward(pose, None, self.shape).keypoints.double().numpy()

    def part_axis(self, p: np.ndarray, radius: float = 0.03) -> tuple[np.ndarray, bool]:
        """The local part axis at surface point p [3] and whether it is defined.

        The axis is the direction nearby normals vary least along (a cylinder's axis); on a flat
        patch two directions tie and there is no axis (False).
        """
        near = np.linalg.norm(self.samples - p, axis=1) < radius
        nn = self.sample_normals[near] if near.sum() >= 8 else self.sample_normals
        w, v = np.linalg.eigh(nn.T @ nn / len(nn))
        return v[:, 0], bool(w[1] > 0.02)

    def palm_frame(self, kp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(palm point [3], palm normal [3], finger direction [3]) of wrist-frame keypoints [21, 3]."""
        palm = 0.3 * kp[0] + 0.7 * kp[[5, 9, 13, 17]].mean(0)
        n = np.cross(kp[5] - kp[0], kp[17] - kp[0])
        n /= np.linalg.norm(n)
        if np.dot(self._fist_kp[[10, 14]].mean(0) - palm, n) < 0:  # the side the fingers curl to
            n = -n
        f = kp[9] - kp[0]
        f -= np.dot(f, n) * n
        return palm, n, f / np.linalg.norm(f)

    def place_all(
        self, t: GraspTemplate, pairs: Pairs, i: int, rng: np.random.Generator, *, limit: int = 4, **kw
    ) -> list[Placement]:
        """Up to ``limit`` hull-clear placements of ``t`` on pair ``i`` in random order (empty:
        ``last_reject`` says why)."""
        return (self._wrap if t.mode == "wrap" else self._antipodal)(t, pairs, i, rng, limit=limit, **kw)

    def _choose(self, pre, R, trans, n_h, max_pen, table_z, rng, stats, limit, backoff_dir=None):
        K = len(R)
        go = matrix_to_axis_angle(torch.as_tensor(R)).numpy()
        E = np.broadcast_to(np.asarray(pre), (K, 15, 3))
        shift = np.zeros(K)
        pen, low = self.collide(E, go, trans)
        if backoff_dir is not None:  # wrap: back off along the normal until the hull clears
            for delta in np.arange(0.002, 0.0301, 0.002):
                bad = pen > max_pen
                if not bad.any():
                    break
                p2, l2 = self.collide(E[bad], go[bad], trans[bad] + delta * backoff_dir)
                pen[bad], low[bad], shift[bad] = p2, l2, delta
            trans = trans + shift[:, None] * backoff_dir[None]
        n_w = R @ n_h
        ok = (pen <= max_pen) & (low >= table_z) & (n_w[:, 2] < 0.7)
        if not ok.any():
            self.last_reject = f"{stats['mode']}: pen {1e3 * pen.min():.1f} mm, low {1e3 * low.max():.1f} mm"
            return []
        closed = torch.as_tensor(stats.pop("_closed"))
        stats["candidates_ok"] = int(ok.sum())
        return [
            Placement(
                torch.as_tensor(pre),
                closed,
                torch.as_tensor(go[k]),
                torch.as_tensor(trans[k]),
                n_w[k],
                {**stats, "backoff_mm": 1e3 * shift[k]},
            )
            for k in rng.permutation(np.flatnonzero(ok))[:limit]
        ]

    def _wrap(self, t, pairs, i, rng, *, limit=4, max_pen=0.5e-3, table_z=-1e-3):
        p1, n1 = pairs.p1[i], pairs.n1[i]
        closed = t.closed_euler(self.side)
        axis, defined = self.part_axis(p1)
        d = np.cross(axis, n1)
        if np.linalg.norm(d) < 0.3:
            defined = False
            d = np.cross(n1, [1.0, 0.0, 0.0] if abs(n1[0]) < 0.9 else [0.0, 1.0, 0.0])
        d /= np.linalg.norm(d)
        pre = t.pre_shape(self.side)
        palm_h, n_h, f_h = self.palm_frame(self.keypoints(pre[None])[0])
        H = np.stack([n_h, f_h, np.cross(n_h, f_h)], 1)
        # Fingers across the part axis (both ways, tilted a little); on a flat patch all round.
        if defined:
            turns = np.concatenate([np.radians([-20.0, -10.0, 0.0, 10.0, 20.0]) + s for s in (0.0, np.pi)])
        else:
            turns = np.arange(12) * (np.pi / 6)
        turns = turns + rng.uniform(-0.08, 0.08)
        Rs = []
        for ang in turns:
            dd = np.cos(ang) * d + np.sin(ang) * np.cross(n1, d)
            Rs.append(np.stack([-n1, dd, np.cross(-n1, dd)], 1) @ H.T)
        R = np.stack(Rs)
        trans = (p1 + n1 * t.palm_gap)[None] - R @ palm_h
        stats = {"mode": "wrap", "width_mm": 1e3 * float(pairs.width[i]), "_closed": closed}
        return self._choose(pre, R, trans, n_h, max_pen, table_z, rng, stats, limit, backoff_dir=n1)

    def _contact_points(
        self, t: GraspTemplate, closed, pre, w: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The two sides' points [3], [3] (wrist frame) where the closing ramp's aperture reaches
        w, and all keypoints [21, 3] there."""
        mask = torch.as_tensor(t.closing_mask())
        target = pre.clone()
        target[mask] = closed[mask]
        target[mask, 2] += t.over_close
        s = torch.linspace(0.0, 1.0, 26, dtype=torch.float64)
        kps = self.keypoints(pre[None] + s[:, None, None] * (target - pre)[None])
        a, b = kps[:, list(t.side_a)].mean(1), kps[:, list(t.opposing)].mean(1)
        ap = np.linalg.norm(a - b, axis=1) - t.pad
        hit = np.flatnonzero(ap <= w)
        c = int(hit[0]) if len(hit) else int(np.argmin(ap))
        return a[c], b[c], kps[c]

    def _antipodal(self, t, pairs, i, rng, *, limit=4, spins=12, max_pen=0.5e-3, table_z=-1e-3):
        p1, p2 = pairs.p1[i], pairs.p2[i]
        w = float(np.linalg.norm(p2 - p1))
        closed = t.closed_euler(self.side)
        scales = torch.linspace(1.0, 0.0, 41, dtype=torch.float64)
        kps = self.keypoints(closed[None] * scales[:, None, None])
        a_pts, b_pts = kps[:, list(t.side_a)].mean(1), kps[:, list(t.opposing)].mean(1)
        ap = np.linalg.norm(a_pts - b_pts, axis=1) - t.pad
        fits = np.flatnonzero(ap >= w + t.clearance)
        j = int(fits[0]) if len(fits) else int(np.argmax(ap))
        if ap[j] < w + 0.3 * t.clearance:
            self.last_reject = f"aperture {1e3 * ap[j]:.0f} mm < width {1e3 * w:.0f} mm"
            return []
        pre = closed * scales[j]
        # Where closing first meets the pair, on the path MuJoCo's ramp drives (close.close_hand:
        # the closing fingers from the pre-shape towards the closed pose plus ``over_close`` of
        # flexion, the others held): the first step whose aperture is down to the width. The two
        # sides' points there go onto p1 and p2, so the pads land on the pair itself, not wherever
        # their arcs cross the surface (off the axis, on one side of a can).
        a_c, b_c, kp_c = self._contact_points(t, closed, pre, w)
        u = (b_c - a_c) / np.linalg.norm(b_c - a_c)
        axis = (p2 - p1) / w
        ang = rng.uniform(0, 2 * math.pi) + np.arange(spins) * (2 * math.pi / spins)
        R = _rodrigues(axis, ang) @ _rot_between(u, axis)
        trans = (0.5 * (p1 + p2))[None] - R @ (0.5 * (a_c + b_c))
        on = self._pads_on_faces(t, kp_c, R, trans, pairs.n1[i], pairs.n2[i])
        if not on.any():
            self.last_reject = "antipodal: a pad off the pair's faces at every spin"
            return []
        R, trans = R[on], trans[on]
        _, n_h, _ = self.palm_frame(kps[j])
        stats = {"mode": "antipodal", "width_mm": 1e3 * w, "aperture_mm": 1e3 * ap[j], "_closed": closed}
        return self._choose(pre, R, trans, n_h, max_pen, table_z, rng, stats, limit)

    def _pads_on_faces(self, t, kp, R, trans, n1, n2, *, max_deg=PAD_FACE_DEG, max_dist=PAD_FACE_DIST):
        """[K] bool: at the contact step each side's pad keypoints (every one of them, not only
        their mean, which is on the pair) lie over the surface facing their pair point's way.

        A tripod whose spin stacks the index above the middle puts the index on a box's top face
        (it then presses the box down, out of the grip) while the mean of the two pads is on the
        side; such spins are dropped before the hull check. kp [21, 3] (wrist frame), R
        [K, 3, 3], trans [K, 3], n1, n2 [3] the outward normals at p1 (side_a) and p2.
        """
        ids = list(t.side_a) + list(t.opposing)
        want = np.array([n1] * len(t.side_a) + [n2] * len(t.opposing))  # [P, 3]
        pts = np.einsum("kij,pj->kpi", R, kp[ids]) + trans[:, None]  # [K, P, 3]
        s, _, nrm = self.sdf.closest(pts.reshape(-1, 3))
        s, nrm = s.reshape(len(R), len(ids)), nrm.reshape(len(R), len(ids), 3)
        facing = np.einsum("kpi,pi->kp", nrm, want) >= math.cos(math.radians(max_deg))
        return (facing & (np.abs(s) <= max_dist)).all(1)
