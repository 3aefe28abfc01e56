"""User meshes: read any obj/ply/stl/glb/off file into the object library's conventions.

:func:`load_user_mesh` reads a file with trimesh, cleans it, optionally repairs or
voxel-remeshes it (:func:`voxel_remesh`), rescales it and places it like a procedural
object (lowest point at z = 0, centred on the z axis); the repair policy is documented on
:func:`load_user_mesh` and in docs/objects.md. :func:`iter_user_meshes` loads a folder.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import trimesh

from gshoi.data.families import USER_PALETTE, object_rng
from gshoi.data.shapes import paint_vertices
from gshoi.errors import FileFormatError, GshoiError, MissingFileError

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
REPAIR_MODES = ("none", "fix", "remesh")
#: Unit factors tried by ``rescale="auto"`` (metres, centimetres, millimetres, inches), in order.
AUTO_UNITS = ((1.0, "m"), (0.01, "cm"), (0.001, "mm"), (0.0254, "in"))
AUTO_RANGE = (0.02, 0.4)  # longest side (m) a graspable object should have
AUTO_FALLBACK = 0.15  # longest side (m) when no unit lands in AUTO_RANGE


def _read_mesh(path: Path) -> trimesh.Trimesh:
    """Read one file into a single Trimesh (scenes baked and concatenated; textures → vertex colours)."""
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises many types for garbage; all mean "unreadable"
        raise FileFormatError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from exc
    geoms = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    meshes = [g for g in geoms if isinstance(g, trimesh.Trimesh) and len(g.faces)]
    if not meshes:
        raise FileFormatError(f"{path}: contains no triangles (point cloud, lines or an empty file?)")
    for g in meshes:
        if g.visual.kind == "texture":
            try:
                g.visual = g.visual.to_color()
            except Exception as exc:  # a missing or odd texture image: keep the geometry
                log.warning("%s: could not sample the texture into vertex colours (%s)", path, exc)
                g.visual = trimesh.visual.ColorVisuals(g)
    mesh = meshes[0] if len(meshes) == 1 else trimesh.util.concatenate(meshes)
    return mesh


def _vertex_colours(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """[V, 4] uint8 colours if the file had any (per-vertex or per-face), else None."""
    vis = mesh.visual
    if vis.kind in ("vertex", "face"):
        return np.asarray(vis.vertex_colors, dtype=np.uint8).copy()
    return None


def _clean(V: np.ndarray, F: np.ndarray, C: np.ndarray | None) -> tuple[trimesh.Trimesh, list[str]]:
    """Always applied: drop non-finite vertices, merge duplicates, remove degenerate/duplicate faces."""
    notes = []
    bad = ~np.isfinite(V).all(1)
    if bad.any():
        F = F[~bad[F].any(1)]
        notes.append(f"dropped {int(bad.sum())} non-finite vertices")
    m = trimesh.Trimesh(V, F, vertex_colors=C, process=False)
    n_v, n_f = len(m.vertices), len(m.faces)
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if len(m.vertices) < n_v or len(m.faces) < n_f:
        notes.append(f"merged/removed {n_v - len(m.vertices)} vertices and {n_f - len(m.faces)} faces")
    return m, notes


def _cap_holes(m: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    """Close each boundary loop with a fan around its centroid (holes of any size, roughly flat).

    Returns the mesh and the number of loops capped; 0 and the input if the boundary is not
    a set of simple loops (non-manifold), which capping cannot fix.
    """
    F = np.asarray(m.faces)
    directed = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = directed[:, 0].astype(np.int64) * len(m.vertices) + directed[:, 1]
    rkey = directed[:, 1].astype(np.int64) * len(m.vertices) + directed[:, 0]
    boundary = directed[~np.isin(key, rkey)]
    if len(boundary) == 0:
        return m, 0
    nxt: dict[int, int] = {}
    for a, b in boundary.tolist():
        if a in nxt:
            return m, 0
        nxt[a] = b
    V = [np.asarray(m.vertices)]
    C = _vertex_colours(m)
    new_f, new_c, loops = [], [], 0
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        while True:
            b = nxt.pop(loop[-1], None)
            if b is None:
                return m, 0
            if b == start:
                break
            loop.append(b)
        if len(loop) < 3:
            return m, 0
        centre = len(m.vertices) + loops
        V.append(np.asarray(m.vertices)[loop].mean(0, keepdims=True))
        if C is not None:
            new_c.append(C[loop].mean(0, keepdims=True).astype(np.uint8))
        ring = np.asarray(loop)
        # A boundary edge a→b belongs to an existing face; the cap's face must hold b→a.
        new_f.append(np.stack([np.roll(ring, -1), ring, np.full(len(ring), centre)], -1))
        loops += 1
    out = trimesh.Trimesh(
        np.concatenate(V),
        np.concatenate([F, *new_f]),
        vertex_colors=None if C is None else np.concatenate([C, *new_c]),
        process=False,
    )
    return out, loops


def voxel_remesh(mesh: trimesh.Trimesh, resolution: int = 64) -> trimesh.Trimesh:
    """Watertight remesh of any triangle soup: marching cubes of its winding-number field.

    The generalised winding number (:func:`gshoi.mesh.winding_number`, ≈ 1 inside, ≈ 0
    outside, robust to holes and flipped faces) is sampled on a grid with ``resolution``
    cells along the longest side (plus 1.5 cells of padding, so that flat faces on the bounding
    box fall between samples) and contoured at 0.5 with scikit-image. Detail below
    one cell is lost; colours transfer from the nearest input vertex.
    """
    from scipy.spatial import cKDTree
    from skimage.measure import marching_cubes

    from gshoi.mesh import winding_number

    lo, hi = mesh.bounds
    pitch = float((hi - lo).max()) / resolution
    n = np.ceil((hi - lo) / pitch).astype(int) + 5
    origin = lo - 1.5 * pitch  # half a cell off: faces on the bounding box fall between samples
    axes = [origin[k] + pitch * np.arange(n[k]) for k in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    w = winding_number(mesh.vertices, mesh.faces, pts).reshape(*n)
    if w.max() < 0.5:
        raise GshoiError("voxel remesh found no inside: the mesh encloses no volume (a flat or open sheet?)")
    verts, faces, _, _ = marching_cubes(w, level=0.5, spacing=(pitch, pitch, pitch))
    out = trimesh.Trimesh(verts + origin, faces, process=True)
    out.update_faces(out.nondegenerate_faces())  # samples exactly at the level give needle faces
    out.remove_unreferenced_vertices()
    if out.volume < 0:
        out.invert()
    C = _vertex_colours(mesh)
    if C is not None:
        _, idx = cKDTree(mesh.vertices).query(out.vertices)
        out.visual.vertex_colors = C[idx]
    return out


def self_intersections(vertices: np.ndarray, faces: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """[K, 2] pairs of faces that pass through each other (not merely touch).

    vertices: [V, 3], faces: [F, 3] with shared vertices merged. Faces sharing an edge are
    neighbours and never count; faces sharing one vertex count when the edge of one opposite
    that vertex crosses the other; other pairs count when any edge of one crosses the other
    (which, for triangles that are not coplanar, is exactly when they intersect). Ends within
    ``tol`` × the mesh size of the other face's plane are touches (float noise, STL's
    float32). Coplanar overlaps are not found here. Candidates: the face pairs whose boxes
    overlap (a compiled sweep and prune, :mod:`gshoi.data._sweep_numba`).
    """
    from gshoi.data import _sweep_numba as kern

    V = np.ascontiguousarray(vertices, dtype=np.float64)
    F = np.ascontiguousarray(faces, dtype=np.int64)
    if len(F) < 2:
        return np.zeros((0, 2), np.int64)
    size = float((V.max(0) - V.min(0)).max())
    eps = tol * size
    T = V[F]  # [F, 3, 3]
    pairs = kern.box_pairs(T.min(1) - eps, T.max(1) + eps)
    hit = np.zeros(len(pairs), bool)
    kern.crossing(V, F, pairs, eps, 1e-10 * size, hit)
    return pairs[hit]


def _nested_parts(m: trimesh.Trimesh, samples: int = 32) -> bool:
    """True if a closed part lies inside another (counting volume twice) or a cavity lies outside.

    Each part's solid is +1 inside if wound outwards, −1 if inwards (a cavity). The mesh is a
    clean solid when the total winding number is 0 or 1 everywhere, so on an outward part the
    other parts must wind 0, on an inward one 1. Measured at up to ``samples`` face centroids
    per part, where the part itself contributes exactly ½ of its sign.
    """
    from gshoi.mesh import winding_number

    labels = trimesh.graph.connected_component_labels(m.face_adjacency, node_count=len(m.faces))
    if labels.max(initial=0) == 0:
        return False
    T = np.asarray(m.triangles)
    signed = np.einsum("ij,ij->i", T[:, 0], np.cross(T[:, 1], T[:, 2]))  # 6 × signed volume
    sign = np.sign(np.bincount(labels, weights=signed))
    picks = np.concatenate([
        idx[np.linspace(0, len(idx) - 1, min(samples, len(idx))).round().astype(int)]
        for idx in (np.flatnonzero(labels == c) for c in range(labels.max() + 1))
    ])  # fmt: skip
    others = winding_number(m.vertices, m.faces, T[picks].mean(1)) - 0.5 * sign[labels[picks]]
    expect = (sign[labels[picks]] < 0).astype(float)
    return bool((np.abs(others - expect) > 0.25).any())


def _overlapping(m: trimesh.Trimesh) -> bool:
    """True if the closed mesh ``m`` passes through itself or holds closed parts inside each other.

    Either breaks signed distances (volume counted twice, a sign flipping inside the solid):
    a handle modelled as a separate body sunk into a cup, a surface folded through itself.
    Two tests, both exact up to float noise: faces that cross (:func:`self_intersections`)
    and parts nested in each other (:func:`_nested_parts`). Thin gaps and sharp creases,
    e.g. where a fused handle meets a cup at a shallow angle, are not overlaps.
    """
    return bool(len(self_intersections(m.vertices, m.faces)) or _nested_parts(m))


def _auto_scale(longest: float) -> tuple[float, str]:
    for factor, unit in AUTO_UNITS:
        if AUTO_RANGE[0] <= longest * factor <= AUTO_RANGE[1]:
            return factor, unit
    return AUTO_FALLBACK / longest, f"fit to {AUTO_FALLBACK} m"


def load_user_mesh(
    path: str | Path,
    *,
    rescale: str | float | None = None,
    repair: str = "fix",
    resolution: int = 64,
    seed: int = 0,
    place: bool = True,
) -> trimesh.Trimesh:
    """Read a user's object mesh (obj, ply, stl, glb/gltf, off) into the library's conventions.

    What happens, in order (each step is listed in ``metadata["repairs"]``):

    1. **read** with trimesh; scenes (glb) are baked and concatenated, textures sampled into
       vertex colours. Unreadable or triangle-free files raise :class:`FileFormatError`.
    2. **clean** (always): drop non-finite vertices, merge duplicate vertices (STL has none
       shared), remove degenerate and duplicate faces and unused vertices.
    3. **repair** if the result is not a closed, consistently wound solid:
       ``"none"`` raises :class:`GshoiError`; ``"fix"`` (default) caps each boundary loop with
       a fan and fixes winding and outward normals, and raises if it is still not a clean
       solid (non-manifold edges, faces passing through each other, or closed parts nested
       in each other, which break signed distances; :func:`self_intersections`);
       ``"remesh"`` does the same but then falls back to :func:`voxel_remesh`
       (``resolution`` cells on the longest side) instead of raising.
    4. **degenerate** check: fewer than 4 faces, a flat box or (near) zero volume raises.
    5. **rescale**: ``None`` keeps the file's units (metres expected; a warning if the
       longest side is outside 2 cm–40 cm); a float multiplies; ``"auto"`` takes the first of
       m, cm, mm, inch that puts the longest side in 2–40 cm, else scales it to 15 cm.
    6. **place** (unless ``place=False``, which keeps the file's frame, e.g. when a pose track
       or fitted Gaussians were made in it): lowest point at z = 0, bounding box centred on z.
    7. **colour**: file colours are kept; a mesh without any gets seeded procedural texture.

    The result's metadata: ``family="user"``, ``id="user-<file stem>"``, ``source``,
    ``scale``, ``repairs``, ``colour``.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"mesh file {path} does not exist")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise FileFormatError(f"{path}: unsupported mesh type {path.suffix!r}; use one of {MESH_SUFFIXES}")
    if repair not in REPAIR_MODES:
        raise GshoiError(f"repair must be one of {REPAIR_MODES}, got {repair!r}")
    raw = _read_mesh(path)
    colours = _vertex_colours(raw)
    mesh, notes = _clean(np.asarray(raw.vertices, dtype=np.float64), np.asarray(raw.faces), colours)
    if len(mesh.faces) < 4:
        raise GshoiError(f"{path}: degenerate mesh ({len(mesh.faces)} usable faces); nothing to grasp")

    def solid(m: trimesh.Trimesh) -> bool:
        return bool(m.is_watertight and m.is_winding_consistent and m.volume > 0 and not _overlapping(m))

    if not solid(mesh):
        why = (
            "open (has holes)"
            if not mesh.is_watertight
            else "inconsistently wound or inside-out"
            if not (mesh.is_winding_consistent and mesh.volume > 0)
            else "self-intersecting or made of overlapping closed parts"
        )
        if repair == "none":
            raise GshoiError(f"{path}: mesh is {why}; load it with repair='fix' or 'remesh' (--repair)")
        mesh, capped = _cap_holes(mesh)
        if capped:
            notes.append(f"capped {capped} hole(s)")
        trimesh.repair.fix_normals(mesh, multibody=True)
        notes.append("fixed winding and normals")
        if not solid(mesh):
            if repair == "fix":
                raise GshoiError(
                    f"{path}: mesh is still not a closed solid after capping holes and fixing normals "
                    "(non-manifold edges, self-intersection or overlapping parts); load it with "
                    "repair='remesh' to voxel-remesh"
                )
            mesh = voxel_remesh(mesh, resolution)
            notes.append(f"voxel-remeshed (winding number, {resolution} cells on the longest side)")
            if not solid(mesh):
                raise GshoiError(f"{path}: voxel remesh did not give a closed solid; check the file")
    ext = mesh.extents
    if ext.min() <= 1e-6 * ext.max() or mesh.volume <= 1e-6 * float(np.prod(ext)):
        raise GshoiError(f"{path}: degenerate mesh (flat or zero volume, extents {ext}); nothing to grasp")
    longest = float(ext.max())
    if rescale is None:
        scale, how = 1.0, "none"
        if not AUTO_RANGE[0] <= longest <= AUTO_RANGE[1]:
            log.warning(
                "%s: longest side is %.4g (metres assumed); pass rescale='auto' or a factor if not",
                path, longest,
            )  # fmt: skip
    elif rescale == "auto":
        scale, how = _auto_scale(longest)
    elif isinstance(rescale, int | float) and not isinstance(rescale, bool) and rescale > 0:
        scale, how = float(rescale), "factor"
    else:
        raise GshoiError(f"rescale must be None, 'auto' or a positive number, got {rescale!r}")
    if scale != 1.0:
        mesh.apply_scale(scale)
        notes.append(f"scaled by {scale:g} ({how})")
    if place:
        cx, cy = mesh.bounds[:, :2].mean(0)
        mesh.apply_translation([-cx, -cy, -mesh.bounds[0, 2]])
    if _vertex_colours(mesh) is None:
        rgba, colour = paint_vertices(
            mesh.vertices, USER_PALETTE, ("bands", "spots"), object_rng("user", seed, 2)
        )
        mesh.visual.vertex_colors = rgba
        colour["procedural"] = True
    else:
        colour = {"procedural": False}
    stem = re.sub(r"[^a-z0-9_]+", "_", path.stem.lower()).strip("_") or "mesh"
    mesh.metadata.clear()
    mesh.metadata.update(
        family="user", seed=int(seed), id=f"user-{stem}", source=str(path), scale=scale,
        repairs=notes, colour=colour, genus=round(1 - mesh.euler_number / 2),
    )  # fmt: skip
    if notes:
        log.info("%s: %s", path, "; ".join(notes))
    return mesh


def iter_user_meshes(
    directory: str | Path,
    *,
    recursive: bool = False,
    on_error: str = "raise",
    **kwargs,
) -> Iterator[trimesh.Trimesh]:
    """Every mesh file in ``directory`` (sorted by name), loaded with :func:`load_user_mesh`.

    ``kwargs`` go to :func:`load_user_mesh`. ``on_error="skip"`` logs a warning and moves on
    instead of raising. Ids stay unique: a clash (``cup.obj`` and ``cup.stl``) appends the suffix.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise MissingFileError(f"mesh directory {directory} does not exist")
    if on_error not in ("raise", "skip"):
        raise GshoiError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    files = sorted(
        p for p in (directory.rglob("*") if recursive else directory.iterdir())
        if p.is_file() and p.suffix.lower() in MESH_SUFFIXES
    )  # fmt: skip
    if not files:
        raise MissingFileError(f"{directory} holds no mesh files ({', '.join(MESH_SUFFIXES)})")
    seen: set[str] = set()
    for f in files:
        try:
            mesh = load_user_mesh(f, **kwargs)
        except GshoiError as exc:
            if on_error == "raise":
                raise
            log.warning("skipping %s: %s", f, exc)
            continue
        oid = mesh.metadata["id"]
        if oid in seen:
            oid = f"{oid}_{f.suffix.lower().lstrip('.')}"
            mesh.metadata["id"] = oid
        seen.add(oid)
        yield mesh


__all__ = [
    "AUTO_FALLBACK",
    "AUTO_RANGE",
    "AUTO_UNITS",
    "MESH_SUFFIXES",
    "REPAIR_MODES",
    "iter_user_meshes",
    "load_user_mesh",
    "self_intersections",
    "voxel_remesh",
]
