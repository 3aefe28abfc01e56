"""Antipodal pairs: the primitive every grasp template is placed on.

A pair is two surface points ``p1``, ``p2`` with outward normals ``n1``, ``n2`` such that the
segment p1→p2 runs through the object's material along −n1 and leaves it at p2 within the
friction cone of n2. Its length is the local width of the part across that axis: the
section of a can, the wall of a cup or a bowl, a mug's handle bar, a book's edge. Two pads
pressing at p1 and p2 hold the part against any force along the axis and, by friction,
across it.
"""

from __future__ import annotations

from dataclasses import dataclass

import igl
import numpy as np
import trimesh


@dataclass
class Pairs:
    """N antipodal pairs (object frame, metres)."""

    p1: np.ndarray  # [N, 3]
    n1: np.ndarray  # [N, 3] outward normal at p1
    p2: np.ndarray  # [N, 3]
    n2: np.ndarray  # [N, 3]

    @property
    def width(self) -> np.ndarray:  # [N]
        return np.linalg.norm(self.p2 - self.p1, axis=1)

    def __len__(self) -> int:
        return len(self.p1)


def antipodal_pairs(
    mesh: trimesh.Trimesh,
    n: int = 3000,
    *,
    seed: int = 0,
    cone_deg: float = 25.0,
    min_z: float = 0.006,
    section: bool = False,
) -> Pairs:
    """Rays from ``n`` area-weighted surface samples, inwards along −n1 (and along its horizontal
    part where that is within ``cone_deg`` of it); the antipodal pairs.

    ``section=False`` ends each pair where the ray first leaves the material (a wall, a handle
    bar, a rim: what fingertips pinch); ``section=True`` where it leaves the object for good (the
    whole cross-section of a cup or a bowl: what a hand wraps). ``cone_deg``: the largest angle
    between the axis and either (inverted) normal; ``min_z``: both points at least this far above
    the table (z = 0), where a pad can reach them.
    """
    return antipodal_pair_sets(mesh, n, seed=seed, cone_deg=cone_deg, min_z=min_z)[section]


def antipodal_pair_sets(
    mesh: trimesh.Trimesh,
    n: int = 3000,
    *,
    seed: int = 0,
    cone_deg: float = 25.0,
    min_z: float = 0.006,
) -> dict[bool, Pairs]:
    """Both sets of :func:`antipodal_pairs` (``False``: first exit, ``True``: section) from one
    pass of the same rays (every ray's hits once, instead of casting each ray twice)."""
    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=seed)
    n1 = mesh.face_normals[fid]
    cos = np.cos(np.radians(cone_deg))
    # Rays along -n1, and also along its horizontal part where that lies within the cone: a
    # cone's or a bottle shoulder's slanted side has its opposite side across a horizontal axis,
    # which the inward normal misses (it runs down into the base); horizontal axes are also the
    # ones a hand reaches above the table.
    horiz = -n1 * np.array([1.0, 1.0, 0.0])
    hn = np.linalg.norm(horiz, axis=1)
    tilt = (hn > 1e-3) & (hn < 1 - 1e-6) & (hn >= cos)  # angle(horiz, -n1) = acos(hn)
    src = np.concatenate([np.arange(len(pts)), np.flatnonzero(tilt)])
    dirs = np.concatenate([-n1, horiz[tilt] / hn[tilt, None]])
    origins = pts[src] - 1e-5 * n1[src]
    V = np.ascontiguousarray(mesh.vertices, np.float64)
    F = np.ascontiguousarray(mesh.faces, np.int64)
    found: dict[bool, tuple[list, list, list]] = {False: ([], [], []), True: ([], [], [])}
    for i in range(len(src)):
        hits = igl.ray_mesh_intersect(origins[i], dirs[i], V, F, first=False)
        if hits:
            for sec, h in ((False, hits[0]), (True, hits[-1])):  # sorted: [0] first, [-1] last
                ray_idx, tri, locs = found[sec]
                ray_idx.append(i)
                tri.append(int(h[0]))
                locs.append(origins[i] + float(h[1]) * dirs[i])
    out = {}
    for sec, (ray_idx, tri, locs) in found.items():
        ray_idx = np.asarray(ray_idx, np.int64)
        locs = np.asarray(locs, np.float64).reshape(-1, 3)
        p1, m1 = pts[src[ray_idx]], n1[src[ray_idx]]
        n2 = mesh.face_normals[np.asarray(tri, np.int64)]
        axis = locs - p1
        w = np.linalg.norm(axis, axis=1)
        ok = w > 1e-4
        ok &= np.einsum("ij,ij->i", axis, n2) >= cos * w
        ok &= (p1[:, 2] > min_z) & (locs[:, 2] > min_z)
        out[sec] = Pairs(p1[ok], m1[ok], locs[ok], n2[ok])
    return out
