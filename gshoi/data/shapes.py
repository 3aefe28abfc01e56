"""Basic watertight test objects, and the mesh toolkit the procedural object library builds on.

Basic shapes (:func:`make_shape`, :data:`BASIC_SHAPES`): box, cylinder (a can), sphere,
torus (a ring) and a mug with a handle. Every mesh is watertight, outward-facing, in
metres, resting with its base at z = 0 and centred on the z axis (the mug's body, not its
handle; world z-up), and carries per-vertex RGBA colours for photometric fitting.

Toolkit (used by :mod:`gshoi.data.families`): 2-D cross-sections made symmetric about the
axis, hollowed into uniform walls and revolved (:func:`revolve`); circles swept along
curves (:func:`tube`); refinement to a triangle budget (:func:`refine`); seeded per-vertex
texture (:func:`paint_vertices`). Everything goes through ``manifold3d``, whose outputs
are closed 2-manifolds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import trimesh

from gshoi.errors import GshoiError

BASIC_SHAPES = ("box", "cylinder", "sphere", "torus", "mug")
TARGET_FACES = 8_000  # default triangle budget of the toolkit
SLIVER_TOLERANCE = 1e-7  # metres: how far weld() may move a boolean's surface
PATTERNS = ("bands", "label", "spots", "checker")


def _finish(
    mesh: trimesh.Trimesh, rgb: tuple[float, float, float], seed: int, name: str, centre: bool = True
) -> trimesh.Trimesh:
    """Sit the mesh on z = 0 (centred on z unless told not to), check it is a closed solid, paint it."""
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)
    mesh.merge_vertices()
    if mesh.volume < 0:
        mesh.invert()
    cx, cy = (mesh.bounds[:, 0].mean(), mesh.bounds[:, 1].mean()) if centre else (0.0, 0.0)
    mesh.apply_translation([-cx, -cy, -mesh.bounds[0, 2]])
    if not mesh.is_watertight:
        raise GshoiError(f"shape {name!r} came out non-watertight; this is a bug in gshoi.data.shapes")
    rng = np.random.default_rng(seed)
    v = mesh.vertices
    # Low-frequency colour variation (a few random plane waves) so photometric fits have texture.
    k = rng.normal(size=(3, 3)) * 60.0
    phase = rng.uniform(0, 2 * np.pi, size=3)
    shade = 0.12 * np.sin(v @ k.T + phase).mean(1, keepdims=True)
    stripes = 0.08 * np.sign(np.sin(v[:, 2:3] * 2 * np.pi / 0.02))
    colour = np.clip(np.asarray(rgb)[None] + shade + stripes * 0.5, 0.0, 1.0)
    rgba = np.concatenate([colour, np.ones((len(v), 1))], 1)
    mesh.visual.vertex_colors = np.round(rgba * 255).astype(np.uint8)
    mesh.metadata["name"] = name
    return mesh


def _from_manifold(m) -> trimesh.Trimesh:
    out = m.to_mesh()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)


def make_shape(name: str, *, scale: float = 1.0, seed: int = 0) -> trimesh.Trimesh:
    """A basic shape by name (see :data:`BASIC_SHAPES`), optionally scaled."""
    if name == "box":  # a tea box, 9 × 6 × 12 cm
        mesh = trimesh.creation.box(extents=(0.09, 0.06, 0.12))
        mesh = mesh.subdivide().subdivide().subdivide()
        rgb = (0.75, 0.35, 0.25)
    elif name == "cylinder":  # a soda can, Ø 66 mm × 122 mm
        mesh = trimesh.creation.cylinder(radius=0.033, height=0.122, sections=64)
        rgb = (0.7, 0.1, 0.12)
    elif name == "sphere":  # an orange, Ø 75 mm
        mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.0375)
        rgb = (0.95, 0.55, 0.1)
    elif name == "torus":  # a bracelet-sized ring, 90 mm across, 16 mm tube
        mesh = trimesh.creation.torus(
            major_radius=0.037, minor_radius=0.008, major_sections=64, minor_sections=24
        )
        rgb = (0.3, 0.5, 0.8)
    elif name == "mug":  # Ø 82 mm × 95 mm, 4 mm walls, 10 mm bottom, a ring handle
        from manifold3d import Manifold

        outer = Manifold.cylinder(0.095, 0.041, 0.041, 96)
        inner = Manifold.cylinder(0.095, 0.037, 0.037, 96).translate((0.0, 0.0, 0.010))
        handle = Manifold.cylinder(0.012, 0.030, 0.030, 64).translate((0.0, 0.0, -0.006)) - Manifold.cylinder(
            0.014, 0.021, 0.021, 64
        ).translate((0.0, 0.0, -0.007))
        handle = handle.rotate((90.0, 0.0, 0.0)).translate((0.041 + 0.012, 0.0, 0.050))
        mesh = _from_manifold((outer + handle) - inner)
        rgb = (0.92, 0.9, 0.82)
    else:
        raise GshoiError(f"unknown shape {name!r}; choose one of {BASIC_SHAPES}")
    if scale != 1.0:
        mesh.apply_scale(scale)
    return _finish(mesh, rgb, seed, name, centre=name != "mug")  # the mug's body axis is z


# -- mesh toolkit for the procedural families (gshoi.data.families) --------------------------
def manifold_api():
    """``(CrossSection, Manifold)`` from manifold3d (imported on first use)."""
    from manifold3d import CrossSection, Manifold

    return CrossSection, Manifold


def offset(cs, delta: float, segments: int):
    """``cs`` offset by ``delta`` (metres; < 0 shrinks) with round joins of ``segments`` per circle.

    The segment count goes positionally: manifold3d 3.x calls it ``circular_segments`` and
    4.x ``quality``, in the same place.
    """
    from manifold3d import JoinType

    return cs.offset(delta, JoinType.Round, 2.0, segments)


def weld(m, tolerance: float = SLIVER_TOLERANCE):
    """A 3-D boolean's result with its slivers collapsed (edges that move the surface < ``tolerance``).

    Where one mesh cuts another, the intersection curve passes within microns of existing
    vertices and leaves needle triangles a few microns long; collapsing them changes the
    surface by at most ``tolerance`` metres. Call it on boolean results only: on flat
    regions it also undoes :func:`refine`.
    """
    return m.simplify(tolerance)


def polygon(points):
    """A CrossSection from one closed polygon [N, 2] of (r, z) points (either orientation)."""
    CrossSection, _ = manifold_api()
    return CrossSection([np.asarray(points, dtype=np.float64)])


def symmetric(cs):
    """A half cross-section (x ≥ 0) made symmetric about the axis, so 2-D offsets stay closed there."""
    return cs + cs.mirror((1.0, 0.0))


def arc(cx: float, cz: float, r: float, a0: float, a1: float, n: int = 12) -> list[tuple[float, float]]:
    """``n`` points on the circle of centre (cx, cz) and radius r, from angle a0 to a1 (rad)."""
    return [(cx + r * math.cos(a), cz + r * math.sin(a)) for a in np.linspace(a0, a1, n)]


def shell(outer, wall: float, z_top: float, r_top: float):
    """Hollow a symmetric solid cross-section: walls of thickness ``wall``, open above ``z_top``.

    The cavity is the inward offset of the outer section extended straight up past its
    rim, so the rim is a flat annulus ``wall`` wide.
    """
    CrossSection, _ = manifold_api()
    ext = outer + CrossSection.square((2 * r_top, 0.2)).translate((-r_top, z_top - 1e-4))
    cavity = offset(ext, -wall, 24)
    return outer - cavity


def _densify(p: np.ndarray, ds: float) -> np.ndarray:
    """Insert points so no polygon edge is longer than ``ds`` (edges on the axis are kept)."""
    out = []
    for a, b in zip(p, np.roll(p, -1, axis=0), strict=True):
        out.append(a)
        length = float(np.linalg.norm(b - a))
        if length > ds and not (abs(a[0]) < 1e-9 and abs(b[0]) < 1e-9):
            k = math.ceil(length / ds)
            out.extend(a + (b - a) * (i / k) for i in range(1, k))
    return np.asarray(out)


def revolve(cs, target: int = TARGET_FACES):
    """Revolve a symmetric (or half) cross-section about z with about ``target`` triangles."""
    CrossSection, _ = manifold_api()
    half = (cs ^ CrossSection.square((1.0, 2.0)).translate((0.0, -1.0))).simplify(2e-6)
    polys = [np.asarray(p, dtype=np.float64) for p in half.to_polygons()]
    for p in polys:  # booleans leave axis points at x ~ 1e-19; revolve needs exactly 0 to close the pole
        p[np.abs(p[:, 0]) < 1e-9, 0] = 0.0
    perim = sum(
        float(np.linalg.norm(b - a))
        for p in polys
        for a, b in zip(p, np.roll(p, -1, axis=0), strict=True)
        if not (abs(a[0]) < 1e-9 and abs(b[0]) < 1e-9)
    )
    r_max = max(float(p[:, 0].max()) for p in polys)
    ds = math.sqrt(2 * math.pi * r_max * perim * 2 / target)
    n = int(np.clip(4 * round(2 * math.pi * r_max / ds / 4), 48, 192))
    return CrossSection([_densify(p, ds) for p in polys]).revolve(n)


def manifold_from_arrays(vertices: np.ndarray, faces: np.ndarray):
    """A Manifold from vertices [V, 3] and faces [F, 3]; raises if they are not an oriented 2-manifold."""
    from manifold3d import Mesh64

    _, Manifold = manifold_api()
    m = Manifold(
        Mesh64(
            vert_properties=np.ascontiguousarray(vertices, dtype=np.float64),
            tri_verts=np.ascontiguousarray(faces, dtype=np.uint64),
        )
    )
    if m.is_empty():
        raise GshoiError(f"swept mesh is not a valid manifold ({m.status()}); a bug in gshoi.data.shapes")
    return m


def tube(
    centre, normal, binormal, radius, *, closed: bool, around: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """Sweep a circle (radius [n] or [n, around]) along a polyline; T = N × B must be the direction.

    Open tubes end in one pole vertex each (the first and last centre points, radius 0
    there); closed tubes wrap around. Faces point outward by construction.
    """
    c, N, B = (np.asarray(a, dtype=np.float64) for a in (centre, normal, binormal))
    th = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    r = np.asarray(radius, dtype=np.float64)
    r = np.broadcast_to(r.reshape(len(c), -1) if r.ndim else r, (len(c), around))
    ring_c = c if closed else c[1:-1]
    ring_r = r if closed else r[1:-1]
    Nn, Bn = (N, B) if closed else (N[1:-1], B[1:-1])
    u = np.cos(th)[None, :, None] * Nn[:, None] + np.sin(th)[None, :, None] * Bn[:, None]
    V = (ring_c[:, None] + ring_r[..., None] * u).reshape(-1, 3)
    n = len(ring_c)
    i, j = np.meshgrid(np.arange(n if closed else n - 1), np.arange(around), indexing="ij")
    a = i * around + j
    b = i * around + (j + 1) % around
    cc = ((i + 1) % n) * around + j
    d = ((i + 1) % n) * around + (j + 1) % around
    F = [np.stack([a, b, cc], -1).reshape(-1, 3), np.stack([b, d, cc], -1).reshape(-1, 3)]
    if not closed:
        p0, p1 = len(V), len(V) + 1
        V = np.vstack([V, c[0], c[-1]])
        jj = np.arange(around)
        F.append(np.stack([np.full(around, p0), (jj + 1) % around, jj], -1))
        last = (n - 1) * around
        F.append(np.stack([np.full(around, p1), last + jj, last + (jj + 1) % around], -1))
    return V, np.concatenate(F)


def refine(m, target: int = TARGET_FACES):
    """Split long edges until the triangle count is near ``target`` (flat faces get texture room)."""
    L = math.sqrt(m.surface_area() / (target * math.sqrt(3) / 4))
    out = m
    for _ in range(6):
        out = m.refine_to_length(L)
        if out.num_tri() <= 1.6 * target:
            break
        L *= math.sqrt(out.num_tri() / target)
    return out


# -- colours --------------------------------------------------------------------------------
def paint_vertices(
    v: np.ndarray,
    palette: Sequence[tuple[float, float, float]],
    patterns: Sequence[str],
    rng: np.random.Generator,
) -> tuple[np.ndarray, dict]:
    """Seeded per-vertex texture → (RGBA uint8 [V, 4], description).

    A base colour from ``palette`` (jittered), multiplicative value noise (random plane
    waves, 1–4 cm wavelengths) and one or two of ``patterns`` (:data:`PATTERNS`: stripes,
    a label band, Gaussian spots, a 3-D checker) in a second colour. ``v``: [V, 3] metres.
    """
    base = np.clip(np.asarray(palette[rng.integers(len(palette))]) + rng.normal(0, 0.04, 3), 0.05, 0.95)
    options = np.array(
        [1 - base, 0.35 * base, np.asarray(palette[rng.integers(len(palette))])[::-1], [0.95] * 3]
    )
    far = np.linalg.norm(options - base, axis=1) >= 0.35  # keep the pattern visible
    pick = (
        rng.choice(np.flatnonzero(far))
        if far.any()
        else int(np.argmax(np.linalg.norm(options - base, axis=1)))
    )
    second = np.clip(options[pick] + rng.normal(0, 0.05, 3), 0.03, 0.97)
    c = np.tile(base, (len(v), 1))
    centre = v.mean(0)
    k = rng.normal(size=(3, 3)) * rng.uniform(40, 160, (3, 1))  # value noise: 1–4 cm wavelengths
    noise = np.sin((v - centre) @ k.T + rng.uniform(0, 2 * np.pi, 3)).mean(1)
    c *= (1 + 0.18 * noise)[:, None]
    chosen = list(rng.choice(patterns, size=min(len(patterns), int(rng.integers(1, 3))), replace=False))
    info: dict = {"base": base.round(3).tolist(), "second": second.round(3).tolist(), "patterns": chosen}
    for pat in chosen:
        if pat in ("bands", "label"):
            d = np.array([0.0, 0.0, 1.0]) if rng.random() < 0.6 else rng.normal(size=3)
            d /= np.linalg.norm(d)
            s = v @ d
            if pat == "bands":
                period = rng.uniform(0.008, 0.03)
                w = 0.5 + 0.5 * np.tanh(6 * np.sin(2 * np.pi * s / period + rng.uniform(0, 2 * np.pi)))
            else:  # one wide label band with a thin pinstripe
                lo, hi = np.quantile(s, [rng.uniform(0.15, 0.35), rng.uniform(0.6, 0.85)])
                w = ((s > lo) & (s < hi)).astype(float) * (0.8 + 0.2 * np.sign(np.sin(s * 900)))
        elif pat == "spots":
            n = int(rng.integers(10, 40))
            ctr = v[rng.integers(len(v), size=n)]
            rad = rng.uniform(0.004, 0.014, n)
            d2 = ((v[:, None] - ctr[None]) ** 2).sum(-1)
            w = np.exp(-d2 / (2 * rad**2)).max(1)
        elif pat == "checker":
            cell = rng.uniform(0.01, 0.03)
            w = (np.floor((v - centre) / cell).sum(1) % 2).astype(float)
        else:
            raise GshoiError(f"unknown colour pattern {pat!r}; choose from {PATTERNS}")
        c = c * (1 - 0.85 * w[:, None]) + second * 0.85 * w[:, None]
    rgba = np.concatenate([np.clip(c, 0, 1), np.ones((len(v), 1))], 1)
    return np.round(rgba * 255).astype(np.uint8), info
