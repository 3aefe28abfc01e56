"""Geometry helpers of grasp synthesis: signed distance, the hand's skin segments, palm placement.

Everything works on the hand's own skin (``forward(..., with_vertices=True)``) and its
``parts`` labels, never on the simulator's collision shapes, so :mod:`gshoi` stays free of
:mod:`sim`. Signed distances come from libigl and are *negative inside* the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from gshoi.hand.topology import FINGER_JOINTS, KEYPOINT_OF_JOINT, NUM_JOINTS, PART_OF_JOINT


@dataclass
class SkinSegments:
    """Which skin vertices move with which finger segment (MANO joint 1…15) or with the palm."""

    segment: dict[int, np.ndarray]  # joint k → vertex ids of the segment distal to k
    palm: np.ndarray  # vertex ids of the carpal and palm parts (rigid with the wrist)
    finger: dict[str, np.ndarray]  # finger name → vertex ids of its three segments

    @classmethod
    def of(cls, hand) -> SkinSegments:
        parts = np.asarray(hand.parts, np.int64)
        seg = {k: np.flatnonzero(parts == PART_OF_JOINT[k]) for k in range(1, NUM_JOINTS)}
        palm = np.flatnonzero(parts <= 1)
        finger = {f: np.concatenate([seg[k] for k in ks]) for f, ks in FINGER_JOINTS.items()}
        return cls(seg, palm, finger)


def segment_keypoints(k: int) -> tuple[int, int]:
    """(proximal, distal) keypoint indices (MediaPipe) of the segment distal to MANO joint k."""
    i = int(KEYPOINT_OF_JOINT[k])
    return i, i + 1


def unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / max(float(np.linalg.norm(v)), 1e-12)


def palm_point(hand, segs: SkinSegments, shape: torch.Tensor, fraction: float) -> np.ndarray:
    """[3] point on the palm's skin (wrist frame) ``fraction`` of the way from the wrist to the
    centre of the four MCPs, moved out to the palm-side (+y) skin."""
    with torch.no_grad():
        out = hand.forward(torch.zeros(1, NUM_JOINTS, 3), None, shape[None], with_vertices=True)
    T = out.frames[0, 0].double().numpy()
    kp = out.keypoints[0].double().numpy()
    p = kp[0] + fraction * (kp[[5, 9, 13, 17]].mean(0) - kp[0])
    local = T[:3, :3].T @ (p - T[:3, 3])
    v = (out.vertices[0].double().numpy()[segs.palm] - T[:3, 3]) @ T[:3, :3]
    near = np.linalg.norm((v - local)[:, [0, 2]], axis=1) < 0.012
    local[1] = float(v[near, 1].max()) if near.any() else local[1] + 0.015
    return local


def wrist_rotation(normal: np.ndarray, finger_dir: np.ndarray) -> np.ndarray:
    """[3, 3] wrist frame (columns x along the fingers, y into the object = −normal, z)."""
    n = unit(normal)
    x = unit(np.asarray(finger_dir, np.float64) - np.dot(finger_dir, n) * n)
    y = -n
    return np.stack([x, y, np.cross(x, y)], 1)


def sample_surface(
    mesh: trimesh.Trimesh, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` area-weighted surface points [N, 3] and their face normals [N, 3] (seeded)."""
    area = np.asarray(mesh.area_faces, np.float64)
    fid = rng.choice(len(area), size=count, p=area / area.sum())
    r = rng.random((count, 2))
    flip = r.sum(1) > 1
    r[flip] = 1 - r[flip]
    tri = np.asarray(mesh.triangles, np.float64)[fid]
    pts = tri[:, 0] + r[:, :1] * (tri[:, 1] - tri[:, 0]) + r[:, 1:] * (tri[:, 2] - tri[:, 0])
    return pts, np.asarray(mesh.face_normals, np.float64)[fid]


@dataclass
class Placement:
    """A chosen palm contact: surface point [3], outward normal [3], finger direction [3] and the
    section measures it was chosen by (``width`` along the fingers, ``ahead`` of the point along
    them, ``thickness`` along −normal; metres)."""

    point: np.ndarray
    normal: np.ndarray
    finger_dir: np.ndarray
    width: float
    ahead: float
    thickness: float
    relaxed: int  # 0: the first preference level met; higher: that many levels dropped


class PlacementSampler:
    """Section-aware choice of where the palm goes (priority 1 of the grasp-yield work).

    Area-weighted surface points rarely land on the narrow parts a hand can wrap, so many
    candidates (point, normal, tangent finger direction) are scored on a dense, fixed surface
    sample of the object: the width of the object's section in the curl plane (spanned by the
    normal and the finger direction, within finger reach of the surface), the part of it ahead
    of the palm point, and the thickness along −normal. Finger directions are horizontal (for
    upright objects approached from the side the fingers wrap around; from above they cross the
    object's narrow horizontal axis). The hand's open and fist skins are moved to each placement
    to reject those reaching below the table (objects resting on z = 0).
    """

    REACH = 0.05  # m, how deep below the palm the fingers' curl reaches
    SLAB = 0.008  # m, half-thickness of the curl-plane slab
    TALL = 0.075  # m, objects at least this tall are approached from the side first

    def __init__(self, mesh: trimesh.Trimesh, samples: int = 4000) -> None:
        rng = np.random.default_rng(0x5EC7)  # fixed: the sample is a property of the mesh
        self.Q, self.QN = sample_surface(mesh, samples, rng)
        lo, hi = np.asarray(mesh.bounds, np.float64)
        self.height = float(hi[2] - lo[2])
        self.floor = float(lo[2])
        self.on_table = abs(self.floor) < 1e-3

    def candidates(self, rng: np.random.Generator, count: int = 160):
        """[K, 3] points, normals, finger directions (seeded), before scoring."""
        idx = rng.choice(len(self.Q), size=count, replace=False)
        P, N = self.Q[idx], self.QN[idx]
        keep = N[:, 2] > -0.3  # never the face on the table nor undersides
        P, N = P[keep], N[keep]
        pts, nrm, dirs = [], [], []
        z = np.array([0.0, 0.0, 1.0])
        for p, n in zip(P, N, strict=True):
            if n[2] > 0.6:  # from above: a few horizontal directions
                a = unit(np.cross(n, [1.0, 0.0, 0.0]))
                b = np.cross(n, a)
                th0 = rng.uniform(0, np.pi / 6)
                ds = [np.cos(th0 + k * np.pi / 6) * a + np.sin(th0 + k * np.pi / 6) * b for k in range(6)]
            else:  # from the side: fingers horizontal, around the object
                h = np.cross(z, n)
                if np.linalg.norm(h) < 1e-6:
                    continue
                ds = [unit(h)]
            for d in ds:
                for sgn in (1.0, -1.0):
                    pts.append(p)
                    nrm.append(n)
                    dirs.append(sgn * unit(d - np.dot(d, n) * n))
        return np.asarray(pts), np.asarray(nrm), np.asarray(dirs)

    def measures(self, P: np.ndarray, N: np.ndarray, D: np.ndarray):
        """Section width [K], the part ahead along the fingers [K], thickness along −normal [K]."""
        width = np.full(len(P), np.inf)
        ahead = np.full(len(P), np.inf)
        thick = np.zeros(len(P))
        for i, (p, n, d) in enumerate(zip(P, N, D, strict=True)):
            r = self.Q - p
            depth = -(r @ n)
            side = r @ np.cross(n, d)
            along = r @ d
            slab = (np.abs(side) < self.SLAB) & (depth > -2e-3) & (depth < self.REACH)
            if slab.sum() > 3:
                width[i] = float(np.ptp(along[slab]))
                ahead[i] = float(along[slab].max())
            line = (np.abs(side) < 0.005) & (np.abs(along) < 0.005)
            thick[i] = float(depth[line].max()) if line.any() else 0.0
        return width, ahead, thick

    def choose(self, rng: np.random.Generator, kind: str, table_z) -> Placement | None:
        """One placement for ``kind``; ``table_z(P, N, D) -> [K, 2]`` gives the lowest skin z of the
        open and the fist hand placed there (see :meth:`gshoi.data.grasps._Grasper.table_z`)."""
        P, N, D = self.candidates(rng)
        if not len(P):
            return None
        W, A, T = self.measures(P, N, D)
        zmin = table_z(P, N, D) if self.on_table else np.full((len(P), 2), np.inf)
        up = N[:, 2] > 0.6
        mid = (P[:, 2] - self.floor > 0.3 * self.height) & (P[:, 2] - self.floor < 0.7 * self.height)
        side_ok = up | mid
        table = (zmin[:, 0] > 2e-3) & (zmin[:, 1] > -5e-3)
        if kind == "power":
            core = (W <= 0.075) & (A >= 0.01) & (A <= 0.055) & (T <= 0.12)
            weight = np.exp(-np.clip(W, 0, 1) / 0.02)
        else:  # fingertip kinds: the opposing tips span the section
            wmax = 0.06 if kind in ("pinch", "lateral") else 0.08
            core = (W >= 0.01) & (W <= wmax) & (A <= 0.05)
            weight = np.exp(-np.clip(W, 0, 1) / 0.03)
        levels = [core & table & side_ok, core & table, table & (W <= 0.1), table, np.ones(len(P), bool)]
        if self.height >= self.TALL:  # upright objects: from the side first (top grasps hold badly)
            levels.insert(0, levels[0] & ~up)
        for level, ok in enumerate(levels):
            if ok.any():
                idx = np.flatnonzero(ok)
                w = weight[idx] + 1e-12
                i = int(idx[rng.choice(len(idx), p=w / w.sum())])
                return Placement(P[i], unit(N[i]), D[i], float(W[i]), float(A[i]), float(T[i]), level)
        return None
