"""Two-sided hand–object penetration: skin inside the object and object inside the hand.

One-sided penetration (the deepest skin vertex inside the object) misses a finger pushed
through a thin wall: a wall 2–5 mm thick holds a skin vertex at most half its thickness
deep, however far the finger went through. The other side catches it: object-surface
samples inside the closed hand skin, each as deep as its distance to the skin.

* ``skin_in_object_mm``: max over skin vertices of the depth inside the object
  (:class:`gshoi.mesh.MeshSDF`, negative inside).
* ``object_in_hand_mm``: max over object samples inside the skin (generalised winding
  number > 0.5, :func:`gshoi.mesh.winding_number`) of their unsigned distance to the skin.

The inside test needs a closed skin. OpenHand's skin is watertight (checked when it is
built, and skinning keeps the topology); MANO's is open at the wrist. Each boundary loop is
closed with a fan of triangles to the loop's centroid (:func:`close_boundary_loops`), so the
wrist opening becomes a flat-ish cap: samples inside the hand near the wrist are measured
to that cap, a surface the real hand does not have. A posed skin may intersect itself at
deep creases (the winding number is then 2 there, still "inside").
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from gshoi.errors import GshoiError
from gshoi.mesh import MeshSDF, winding_number


def _points(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise GshoiError(f"{name} must be an [N, 3] array of points, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise GshoiError(f"{name} holds non-finite values (NaN or inf)")
    return a


def _faces(f, n_vertices: int, name: str) -> np.ndarray:
    a = np.asarray(f)
    if a.ndim != 2 or a.shape[1] != 3 or not np.issubdtype(a.dtype, np.integer):
        raise GshoiError(f"{name} must be an [T, 3] integer array of triangles, got {a.dtype} {a.shape}")
    if len(a) and (a.min() < 0 or a.max() >= n_vertices):
        raise GshoiError(f"{name} index vertices outside 0…{n_vertices - 1} (got {a.min()}…{a.max()})")
    return a.astype(np.int64)


def close_boundary_loops(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Close every hole of a consistently oriented triangle mesh with a fan to the hole's centroid.

    vertices [V, 3], faces [T, 3] → (vertices [V + L, 3], faces [T + B, 3], L holes closed), B the
    number of boundary edges. A boundary edge is a directed edge (a, b) of a face whose reverse
    (b, a) is in no face; the cap triangle (b, a, centroid) runs it the other way, so the closed
    mesh stays consistently oriented. A watertight mesh comes back unchanged (L = 0).
    """
    f = np.asarray(faces, np.int64)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    n = int(max(len(vertices), directed.max() + 1 if len(directed) else 0))
    code = directed[:, 0] * n + directed[:, 1]
    reverse = directed[:, 1] * n + directed[:, 0]
    boundary = directed[~np.isin(code, reverse)]
    if len(boundary) == 0:
        return np.asarray(vertices, np.float64), f, 0
    nxt: dict[int, list[int]] = defaultdict(list)
    for a, b in boundary.tolist():
        nxt[a].append(b)
    if any(len(v) != 1 for v in nxt.values()):
        raise GshoiError(
            "the skin mesh's boundary is not a set of simple loops (a vertex starts two boundary "
            "edges): cannot close it for the inside test; repair the mesh or pass a watertight skin"
        )
    V = [np.asarray(vertices, np.float64)]
    caps = []
    seen: set[int] = set()
    centre = len(vertices)
    for start in list(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        while (b := nxt[loop[-1]][0]) != start:
            if b in seen or b not in nxt:
                raise GshoiError("the skin mesh's boundary edges do not form closed loops: cannot close it")
            loop.append(b)
            seen.add(b)
        ring = np.array(loop)
        V.append(V[0][ring].mean(0, keepdims=True))
        caps.append(np.stack([np.roll(ring, -1), ring, np.full(len(ring), centre)], 1))
        centre += 1
    return np.concatenate(V), np.concatenate([f, *caps]), len(caps)


def two_sided_penetration(
    skin_vertices: np.ndarray,
    skin_faces: np.ndarray,
    obj,
    object_samples: np.ndarray,
) -> dict:
    """Penetration measured from both sides: skin in the object and object in the hand.

    Args:
        skin_vertices: [V, 3] posed hand skin (the object's frame, metres).
        skin_faces: [T, 3] its triangles (open skins are closed first, see the module notes).
        obj: the object: a :class:`~gshoi.mesh.MeshSDF` or anything with ``vertices`` and
            ``faces`` (a watertight trimesh.Trimesh), same frame.
        object_samples: [S, 3] points on the object's surface (e.g. area-uniform samples); their
            spacing bounds how well ``object_in_hand_mm`` finds the deepest point.
    Returns:
        ``skin_in_object_mm`` and ``object_in_hand_mm`` (max depths, 0 when nothing is inside),
        ``skin_vertices_inside`` and ``object_samples_inside`` (counts), ``holes_closed``.
    """
    V = _points(skin_vertices, "skin_vertices")
    F = _faces(skin_faces, len(V), "skin_faces")
    S = _points(object_samples, "object_samples")
    if isinstance(obj, MeshSDF):
        sdf = obj
    elif hasattr(obj, "vertices") and hasattr(obj, "faces"):
        sdf = MeshSDF.of(obj)
    else:
        raise GshoiError(f"obj must be a MeshSDF or a mesh with vertices and faces, got {type(obj).__name__}")
    d_skin = sdf.distance(V)  # [V], negative inside the object
    skin_in = float(max(0.0, -d_skin.min())) if len(V) else 0.0

    Vc, Fc, holes = close_boundary_loops(V, F)
    lo, hi = Vc.min(0), Vc.max(0)
    near = np.flatnonzero(np.all((S >= lo) & (S <= hi), axis=1))  # only these can be inside the hand
    depth = np.zeros(0)
    if len(near):
        inside = near[winding_number(Vc, Fc, S[near]) > 0.5]
        if len(inside):
            depth = np.abs(MeshSDF(Vc, Fc).distance(S[inside]))
    return {
        "skin_in_object_mm": 1e3 * skin_in,
        "object_in_hand_mm": 1e3 * float(depth.max()) if len(depth) else 0.0,
        "skin_vertices_inside": int((d_skin < 0).sum()),
        "object_samples_inside": len(depth),
        "holes_closed": holes,
    }
