"""Small mesh utilities in numpy: winding numbers, inside tests, self-intersection checks."""

from __future__ import annotations

import numpy as np


def winding_number(vertices, faces, points) -> np.ndarray:
    """Generalised winding number (≈ 1 inside, ≈ 0 outside) at points: [N, 3] → [N].

    Uses libigl's fast (hierarchical) winding number; :func:`winding_number_reference`
    is the brute-force definition it is tested against.
    """
    import igl

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return np.asarray(igl.fast_winding_number(v, f, np.ascontiguousarray(points, dtype=np.float64)))


def winding_number_reference(vertices, faces, points, chunk: int = 128) -> np.ndarray:
    """Generalised winding number of a closed triangle mesh at query points.

    vertices: [V, 3], faces: [F, 3] (counter-clockwise seen from outside), points: [N, 3]
    → [N], ≈ 1 inside and ≈ 0 outside (Van Oosterom–Strackee solid angles / 4π).
    Runs in torch (float64, all cores); brute force O(N·F).
    """
    import torch

    V = torch.as_tensor(np.asarray(vertices), dtype=torch.float64)
    tri = V[torch.as_tensor(np.asarray(faces), dtype=torch.long)]  # [F, 3, 3]
    P = torch.as_tensor(np.asarray(points), dtype=torch.float64)
    out = torch.empty(len(P), dtype=torch.float64)
    for s in range(0, len(P), chunk):
        d = tri.unsqueeze(0) - P[s : s + chunk, None, None, :]  # [n, F, 3, 3]
        a, b, c = d.unbind(-2)
        la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
        det = (a * torch.linalg.cross(b, c)).sum(-1)
        den = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
        out[s : s + chunk] = torch.atan2(det, den).sum(-1) / (2.0 * torch.pi)
    return out.numpy()


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, weighting: str = "area") -> np.ndarray:
    """Unit vertex normals [V, 3] from vertices [V, 3] and faces [F, 3].

    ``weighting="area"`` (smooth shading, the hand's surfels) sums face normals weighted
    by face area; ``"angle"`` weights unit face normals by the face's corner angle (the
    pseudonormal of Bærentzen & Aanæs), which points outward at creases however the
    faces around them are split, so inside/outside tests should use it.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    t = v[f]  # [F, 3, 3]
    fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    n = np.zeros_like(v)
    if weighting == "area":
        for i in range(3):
            np.add.at(n, f[:, i], fn)
    elif weighting == "angle":
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
        for i in range(3):
            a, b = t[:, (i + 1) % 3] - t[:, i], t[:, (i + 2) % 3] - t[:, i]
            cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-30)
            np.add.at(n, f[:, i], fn * np.arccos(np.clip(cos, -1.0, 1.0))[:, None])
    else:
        raise ValueError(f"weighting must be 'area' or 'angle', not {weighting!r}")
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)


def buried_fraction(
    vertices: np.ndarray, faces: np.ndarray, offset: float = 1e-3, stride: int = 1
) -> tuple[float, np.ndarray]:
    """Fraction of surface vertices that lie inside the mesh's own volume.

    Each (every ``stride``-th) vertex is pushed ``offset`` outwards along its angle-weighted
    normal (outward at creases, e.g. where a handle meets a body); on
    a mesh without self-intersection that point is outside (winding ≈ 0). Where the
    surface folds into itself, or one part passes into another, it is inside. Returns
    the fraction and the indices of the buried vertices.
    """
    idx = np.arange(0, len(vertices), stride)
    n = vertex_normals(vertices, faces, weighting="angle")[idx]
    w = winding_number(vertices, faces, np.asarray(vertices)[idx] + offset * n)
    buried = idx[w > 0.5]
    return len(buried) / len(idx), buried


class MeshSDF:
    """Signed distance to a watertight mesh (libigl, pseudonormal sign): negative inside, metres.

    The one signed distance of gshoi: metrics, grasp synthesis, the grasp constructor and
    the object fit all use it. Build it once per mesh and query many times.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        from gshoi.errors import require

        self._igl = require("igl", "data")
        self.V = np.ascontiguousarray(vertices, dtype=np.float64)
        self.F = np.ascontiguousarray(faces, dtype=np.int64)
        e1, e2 = self.V[self.F[:, 1]] - self.V[self.F[:, 0]], self.V[self.F[:, 2]] - self.V[self.F[:, 0]]
        fn = np.cross(e1, e2)
        self.face_normals = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)

    @classmethod
    def of(cls, mesh) -> MeshSDF:
        """From anything with ``vertices`` and ``faces`` (a trimesh.Trimesh)."""
        return cls(mesh.vertices, mesh.faces)

    def _query(self, points: np.ndarray):
        P = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        if len(P) == 0:
            return P, np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
        s, tri, closest, _ = self._igl.signed_distance(
            P, self.V, self.F, self._igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL
        )
        return P, np.asarray(s, np.float64).reshape(-1), np.asarray(tri).reshape(-1), np.asarray(closest)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """points [..., 3] → signed distance [P] (flattened)."""
        return self._query(points)[1]

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """points [..., 3] → (signed distance [P], closest surface point [P, 3], outward normal [P, 3]).

        The normal is the direction from the closest point to the query (flipped inside), or
        the face normal for queries on the surface.
        """
        P, s, tri, closest = self._query(points)
        d = P - closest
        norm = np.linalg.norm(d, axis=1, keepdims=True)
        n = np.where(norm > 1e-9, np.sign(s)[:, None] * d / np.maximum(norm, 1e-12), self.face_normals[tri])
        return s, closest, n


def signed_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed distance of points [P, 3] to a watertight mesh, negative inside → [P] (metres)."""
    return MeshSDF(vertices, faces).distance(points)
