"""Objects for simulation: a watertight mesh, its convex pieces (CoACD, cached) and mass properties.

MuJoCo collides meshes as their convex hulls, so a concave object (a mug, a torus) must be
decomposed into convex pieces. CoACD takes seconds per object, so the pieces are computed
once and cached: next to the mesh file (``<mesh>.hulls-<key>.npz``) when that folder is
writable, else in the cache folder (``$GSHOI_CACHE`` or ``~/.cache/gshoi``). The key hashes
the mesh and every setting that changes the pieces. A mesh whose volume fills its convex
hull (within ``convex_tolerance``) skips CoACD and uses its hull.

Mass properties (mass, centre of mass, inertia) come from the watertight mesh itself, not
from the overlapping hulls, at the configured density.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gshoi.errors import FileFormatError, GshoiError, require
from sim.config import ObjectConfig

log = logging.getLogger(__name__)

#: Bump when the decomposition procedure changes, to invalidate old caches.
DECOMPOSITION_VERSION = 1


@dataclass
class ObjectAsset:
    """An object ready for a scene (object frame = the mesh's frame, metres)."""

    name: str
    mesh: trimesh.Trimesh
    hulls: list[tuple[np.ndarray, np.ndarray]]  # (vertices [n, 3], faces [m, 3]) per convex piece
    mass: float  # kg
    com: np.ndarray  # [3] centre of mass
    inertia: np.ndarray  # [3, 3] about the centre of mass, object axes
    volume: float  # m³ (of the mesh)
    convex: bool  # True: one hull, CoACD skipped
    cache_path: Path | None = None
    decompose_s: float = 0.0  # time spent decomposing (0 when read from the cache)
    from_cache: bool = False

    def summary(self) -> dict:
        return {
            "name": self.name,
            "mass_kg": round(self.mass, 5),
            "volume_cm3": round(self.volume * 1e6, 3),
            "hulls": len(self.hulls),
            "convex": self.convex,
            "from_cache": self.from_cache,
            "decompose_s": round(self.decompose_s, 3),
        }


def load_mesh(
    spec: str | Path | trimesh.Trimesh, *, repair: str = "fix"
) -> tuple[trimesh.Trimesh, str, Path | None]:
    """A mesh from an object spec (:mod:`gshoi.data.object_spec`) or a Trimesh → (mesh, name, file or None).

    Spec forms: ``shape:NAME``, a family instance ``FAMILY-NNNN`` or a mesh file (read with
    ``repair``, kept in its own frame so that tracks made for it stay aligned).
    """
    from gshoi.data.object_spec import load_object_mesh, parse_object_spec

    if isinstance(spec, trimesh.Trimesh):
        return spec, str(spec.metadata.get("name", "mesh")), None
    parsed = parse_object_spec(spec)
    return load_object_mesh(parsed, repair=repair), parsed.label, parsed.path


def cache_key(mesh: trimesh.Trimesh, cfg: ObjectConfig) -> str:
    """Hash of the mesh and of every setting that changes its convex pieces."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    settings = {
        "version": DECOMPOSITION_VERSION,
        "coacd": vars(cfg.coacd),
        "convex_tolerance": cfg.convex_tolerance,
    }
    h.update(json.dumps(settings, sort_keys=True).encode())
    return h.hexdigest()[:20]


def _cache_file(name: str, key: str, source: Path | None, cfg: ObjectConfig) -> Path:
    """Next to the source mesh when writable; else in the cache folder."""
    from sim.constants import default_cache_dir

    if cfg.cache_dir is None and source is not None:
        folder = source.parent
        probe = folder / f".{source.name}.write-test"
        try:
            probe.touch()
            probe.unlink()
            return folder / f"{source.name}.hulls-{key}.npz"
        except OSError:
            log.info("%s is not writable: caching its convex pieces in the cache folder", folder)
    folder = Path(cfg.cache_dir) if cfg.cache_dir is not None else default_cache_dir() / "hulls"
    return folder / f"{name}.hulls-{key}.npz"


def is_convex(mesh: trimesh.Trimesh, tolerance: float) -> bool:
    """Whether the mesh fills its convex hull up to ``tolerance`` (relative volume)."""
    hull_volume = float(mesh.convex_hull.volume)
    return hull_volume > 0 and abs(float(mesh.volume)) >= (1.0 - tolerance) * hull_volume


def decompose(mesh: trimesh.Trimesh, cfg: ObjectConfig) -> tuple[list[tuple[np.ndarray, np.ndarray]], bool]:
    """Convex pieces of a mesh: its hull when it is convex, else CoACD's pieces."""
    if is_convex(mesh, cfg.convex_tolerance):
        hull = mesh.convex_hull
        return [(np.asarray(hull.vertices, np.float64), np.asarray(hull.faces, np.int64))], True
    coacd = require("coacd", "sim")
    coacd.set_log_level("error")
    c = cfg.coacd
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)),
        threshold=c.threshold,
        max_convex_hull=c.max_convex_hull,
        resolution=c.resolution,
        preprocess_resolution=c.preprocess_resolution,
        mcts_nodes=c.mcts_nodes,
        mcts_iterations=c.mcts_iterations,
        mcts_max_depth=c.mcts_max_depth,
        max_ch_vertex=c.max_ch_vertex,
        seed=c.seed,
    )
    hulls = [(np.asarray(v, np.float64), np.asarray(f, np.int64)) for v, f in parts if len(v) >= 4]
    if not hulls:
        raise GshoiError("CoACD returned no convex pieces; check that the mesh is a closed solid")
    return hulls, False


def _read_cache(path: Path) -> tuple[list[tuple[np.ndarray, np.ndarray]], bool] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            n = int(z["count"])
            hulls = [(z[f"v{i}"], z[f"f{i}"]) for i in range(n)]
            return hulls, bool(z["convex"])
    except (OSError, KeyError, ValueError) as exc:
        log.warning("ignoring unreadable hull cache %s (%s)", path, exc)
        return None


def _write_cache(path: Path, hulls: list[tuple[np.ndarray, np.ndarray]], convex: bool) -> None:
    arrays: dict[str, np.ndarray] = {"count": np.array(len(hulls)), "convex": np.array(convex)}
    for i, (v, f) in enumerate(hulls):
        arrays[f"v{i}"], arrays[f"f{i}"] = v, f
    from gshoi.io import atomic_path

    try:  # atomic, under a name of its own: parallel workers never read (or write) half a file
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    except OSError as exc:
        log.warning("could not write hull cache %s (%s); decomposition will be repeated", path, exc)


def load_object(
    spec: str | Path | trimesh.Trimesh, cfg: ObjectConfig | None = None, *, repair: str = "fix"
) -> ObjectAsset:
    """Load (or make) an object mesh and its convex pieces, decomposing at most once per key.

    ``spec``: an object spec (``shape:NAME``, ``FAMILY-NNNN`` or a mesh file, read with
    ``repair``) or a Trimesh.
    """
    cfg = ObjectConfig() if cfg is None else cfg
    mesh, name, source = load_mesh(spec, repair=repair)
    if not mesh.is_watertight:
        log.warning("object %s is not watertight: mass and intersection volume are approximate", name)
    if mesh.volume < 0:
        mesh = mesh.copy()
        mesh.invert()
    key = cache_key(mesh, cfg)
    path = _cache_file(name, key, source, cfg)
    cached = _read_cache(path) if path.exists() else None
    elapsed = 0.0
    if cached is None:
        t0 = time.perf_counter()
        hulls, convex = decompose(mesh, cfg)
        elapsed = time.perf_counter() - t0
        log.info("decomposed %s into %d convex piece(s) in %.2f s", name, len(hulls), elapsed)
        _write_cache(path, hulls, convex)
    else:
        hulls, convex = cached
    volume = (
        float(mesh.volume)
        if mesh.is_watertight
        else float(sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in hulls))
    )
    if not volume > 0:
        raise FileFormatError(f"object {name}: mesh encloses no volume; give a closed, outward-facing mesh")
    if mesh.is_watertight:
        props = mesh.mass_properties
        com, inertia = np.asarray(props["center_mass"]), np.asarray(props["inertia"]) * cfg.density
    else:  # approximate with the union of hulls (overlaps counted twice, but only as a fallback)
        merged = trimesh.util.concatenate([trimesh.Trimesh(v, f).convex_hull for v, f in hulls])
        com, inertia = merged.center_mass, merged.moment_inertia * cfg.density
    return ObjectAsset(
        name=name,
        mesh=mesh,
        hulls=hulls,
        mass=volume * cfg.density,
        com=np.asarray(com, np.float64),
        inertia=np.asarray(inertia, np.float64),
        volume=volume,
        convex=convex,
        cache_path=path,
        decompose_s=elapsed,
        from_cache=cached is not None,
    )
