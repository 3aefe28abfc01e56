"""Procedural object library: seeded families of watertight, coloured, real-sized meshes.

``make_object(family, seed)`` samples a family's parameters from its documented ranges
(:data:`FAMILIES`, docs/objects.md) and builds the mesh. Every object is

* a closed, outward-facing 2-manifold (checked; a generator that produces anything else
  raises :class:`ObjectBuildError`: that is a bug, never silently repaired),
* in metres, resting with its lowest point at z = 0 and centred on the z axis (the
  revolution axis for turned objects, e.g. a mug's body; the bounding-box centre otherwise),
* 2k–20k triangles, thin parts (a wine-glass stem, a mug handle) being real solids,
* painted with seeded per-vertex RGBA texture (bands, spots, value noise) so that
  photometric fitting has something to lock on to.

Turned objects are revolved 2-D cross-sections (booleans and offsets in 2-D give uniform
walls); tubes (banana, mug handle) are swept circles; everything is combined with
``manifold3d`` (the toolkit is in :mod:`gshoi.data.shapes`). Instances are named by
:func:`object_id` (``mug-0003``); user meshes live in :mod:`gshoi.data.user_mesh`.
"""

from __future__ import annotations

import logging
import math
import re
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from gshoi.data.shapes import (
    arc,
    manifold_api,
    manifold_from_arrays,
    offset,
    paint_vertices,
    polygon,
    refine,
    revolve,
    shell,
    symmetric,
    tube,
    weld,
)
from gshoi.errors import GshoiError

log = logging.getLogger(__name__)


GENERATOR_VERSION = 2  # 2: mugs and mallets welded after booleans, revolved poles closed exactly
MIN_FACES, MAX_FACES = 2_000, 20_000


class ObjectBuildError(GshoiError):
    """A procedural generator produced an invalid mesh (a bug in gshoi.data.families)."""


@dataclass(frozen=True)
class Param:
    """A sampled parameter: uniform in [lo, hi] (integers if ``integer``)."""

    lo: float
    hi: float
    doc: str
    unit: str = "m"
    integer: bool = False

    def sample(self, rng: np.random.Generator) -> float:
        if self.integer:
            return int(rng.integers(int(self.lo), int(self.hi) + 1))
        return float(rng.uniform(self.lo, self.hi))


Extents = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]


@dataclass(frozen=True)
class Family:
    """One procedural family: parameter ranges, topology and the envelope of its sizes."""

    name: str
    description: str
    params: dict[str, Param]
    genus: int  # handles: 1 for the mug and the torus, else 0
    extents: Extents  # (lo, hi) of the bounding-box sides x, y, z (m) over the parameter ranges
    axis: str  # "revolution" (z is the symmetry axis) or "bbox" (bounding box centred on z)
    palette: tuple[tuple[float, float, float], ...]
    patterns: tuple[str, ...]  # colour patterns drawn from: bands, label, spots, checker
    build: Callable[[dict, np.random.Generator], object]

    def sample(self, seed: int) -> dict[str, float]:
        rng = object_rng(self.name, seed, 0)
        return {k: p.sample(rng) for k, p in self.params.items()}


def object_rng(family: str, seed: int, stream: int) -> np.random.Generator:
    """Independent random streams per (family, seed, purpose): mug-3 and can-3 are unrelated.

    Streams: 0 samples the parameters, 1 feeds the builder, 2 paints the texture.
    """
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(family.encode()), stream]))


# -- family builders (params in metres / radians) --------------------------------------------
def _box(p, rng):
    _, Manifold = manifold_api()
    return refine(Manifold.cube((p["x"], p["y"], p["z"]), center=True))


def _can(p, rng):
    r, h, b = p["radius"], p["height"], p["bevel"]
    pts = [(0, 0), *arc(r - b, b, b, -math.pi / 2, 0), *arc(r - b, h - b, b, 0, math.pi / 2), (0, h)]
    return revolve(symmetric(polygon(pts)))


def _bottle(p, rng):
    R, hb, hs, rn, hn, hc = (p[k] for k in ("radius", "body", "shoulder", "neck_radius", "neck", "cap"))
    f, rc = 0.004, rn + 0.0015
    s = np.linspace(0, 1, 16)[1:]
    shoulder = [(rn + (R - rn) * (1 + math.cos(math.pi * t)) / 2, hb + t * hs) for t in s]
    z1 = hb + hs + hn
    pts = [
        (0, 0),
        *arc(R - f, f, f, -math.pi / 2, 0),
        (R, hb),
        *shoulder,
        (rn, z1),
        (rc, z1),
        *arc(rc - 0.001, z1 + hc - 0.001, 0.001, 0, math.pi / 2, 6),
        (0, z1 + hc),
    ]
    return revolve(symmetric(polygon(pts)))


def _mug(p, rng):
    R, H, w, bt, tr = (p[k] for k in ("radius", "height", "wall", "bottom", "handle_radius"))
    f = 0.004
    outer = symmetric(polygon([(0, 0), *arc(R - f, f, f, -math.pi / 2, 0), (R, H), (0, H)]))
    rc = R - w
    cavity = symmetric(
        polygon([(0, bt), *arc(rc - f, bt + f, f, -math.pi / 2, 0), (rc, H + 0.05), (0, H + 0.05)])
    )
    body = revolve(outer, 6_000)
    # Handle: a circular tube swept along an ellipse in the xz plane, entering the wall twice.
    xc, az = R - w / 2, p["handle_height"] * H / 2
    ax, zc = p["handle_reach"] + w / 2, 0.52 * H
    phi = np.linspace(0, 2 * np.pi, 96, endpoint=False)
    c = np.stack([xc + ax * np.cos(phi), np.zeros_like(phi), zc + az * np.sin(phi)], -1)
    T = np.stack([-ax * np.sin(phi), np.zeros_like(phi), az * np.cos(phi)], -1)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    N = np.stack([T[:, 2], np.zeros_like(phi), -T[:, 0]], -1)  # B × T with B = +y
    handle = manifold_from_arrays(*tube(c, N, np.tile([0.0, 1.0, 0.0], (96, 1)), tr, closed=True, around=20))
    return weld((body + handle) - revolve(cavity, 6_000))


def _bowl(p, rng):
    R, D, w, fb = p["radius"], p["depth"], p["wall"], p["base"]
    b = D / math.sqrt(1 - fb**2)  # ellipse semi-axis in z so the flat base has radius fb·R at z = 0
    a0 = -math.asin(math.sqrt(1 - fb**2))
    pts = [(0, 0), *arc(0, D, 1.0, a0, 0, 40), (0, D)]
    pts = [(0, 0)] + [(R * x, D + b * (z - D)) for x, z in pts[1:-1]] + [(0, D)]
    return revolve(shell(symmetric(polygon(pts)), w, D, R), 6_000)


def _cup(p, rng):
    CrossSection, _ = manifold_api()
    Rt, H, w = p["top_radius"], p["height"], p["wall"]
    Rb = Rt * p["taper"]
    bead = 0.8 * w
    outer = symmetric(polygon([(0, 0), (Rb, 0), (Rt, H - bead), (0, H - bead)]))
    cup = shell(outer, w, H - bead, Rt)
    rim = CrossSection.circle(bead, 16).translate((Rt - w / 2 + bead / 2, H - bead))
    return revolve(cup + symmetric(rim))


def _sphere(p, rng):
    _, Manifold = manifold_api()
    return Manifold.sphere(p["radius"], 112)


def _fruit(p, rng):
    _, Manifold = manifold_api()
    r, squash, bumps, lobes, lobe_amp, dimple = (
        p[k] for k in ("radius", "squash", "bumps", "lobes", "lobe_depth", "dimple")
    )
    dirs = rng.normal(size=(12, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    amp = rng.uniform(-1, 1, 12)
    width = rng.uniform(0.5, 1.0, 12)

    def warp(v):
        v = np.asarray(v, dtype=np.float64)
        u = v / np.linalg.norm(v, axis=1, keepdims=True)
        field = (amp * np.exp(-(1 - u @ dirs.T) / (0.5 * width**2))).sum(1)
        s = 1 + bumps * field / np.abs(field).max()  # bump amplitude exactly ``bumps``
        s += lobe_amp * np.cos(lobes * np.arctan2(u[:, 1], u[:, 0])) * (1 - u[:, 2] ** 2)
        s -= dimple * (np.exp(-(1 - u[:, 2]) / 0.08) + 0.5 * np.exp(-(1 + u[:, 2]) / 0.08))
        out = u * (r * s)[:, None]
        out[:, 2] *= squash
        return out

    return Manifold.sphere(1.0, 112).warp_batch(warp)


def _ellipsoid(p, rng):
    _, Manifold = manifold_api()
    a = p["a"]
    b = a * p["b_over_a"]
    return Manifold.sphere(1.0, 112).scale((a, b, b * p["c_over_b"]))


def _torus(p, rng):
    CrossSection, _ = manifold_api()
    ring = CrossSection.circle(p["tube_radius"], 32).translate((p["major_radius"], p["tube_radius"]))
    return revolve(symmetric(ring))


def _cone(p, rng):
    CrossSection, _ = manifold_api()
    R, H, rt = p["radius"], p["height"], p["tip_radius"]
    tip = arc(0, H - rt, rt, 0, math.pi, 16)
    pts = np.array([(R, 0), (R, 0.001), *tip, (-R, 0.001), (-R, 0)])
    return revolve(CrossSection.hull_points(pts))


def _book(p, rng):
    CrossSection, Manifold = manifold_api()
    w, d, t, rc = p["width"], p["depth"], p["thickness"], p["corner"]
    rect = offset(CrossSection.square((w - 2 * rc, d - 2 * rc), center=True), rc, 32)
    return refine(Manifold.extrude(rect, t))


def _wine_glass(p, rng):
    CrossSection, _ = manifold_api()
    Rf, tf, rs, hs = p["foot_radius"], p["foot_thickness"], p["stem_radius"], p["stem_height"]
    Rb, hb, w = p["bowl_radius"], p["bowl_height"], p["wall"]
    Rr, tm = Rb * p["rim"], 0.45
    z0 = tf + hs
    t = np.linspace(0, 1, 48)
    r = np.where(
        t <= tm,
        Rb * np.sqrt(np.clip(1 - ((t - tm) / tm) ** 2, 0, 1)),
        Rr + (Rb - Rr) * np.cos(np.pi / 2 * (t - tm) / (1 - tm)),
    )
    bowl = symmetric(polygon([(0, z0), *zip(r[1:], z0 + hb * t[1:], strict=True), (0, z0 + hb)]))
    bowl = shell(bowl, w, z0 + hb, Rr)
    flare = 3 * rs
    foot = polygon(
        [(0, 0), (Rf - tf / 2, 0), *arc(Rf - tf / 2, tf / 2, tf / 2, -math.pi / 2, math.pi / 2, 10)]
    )
    foot = foot + polygon(
        [
            (0, 0),
            (rs + flare, 0),
            (rs + flare, tf),
            *arc(rs + flare, tf + flare, flare, -math.pi / 2, -math.pi, 10)[1:],
            (0, tf + flare),
        ]
    )
    stem = CrossSection.square((rs, z0 + 0.006)).translate((0, 0))
    neck = polygon([(0, z0 - 0.012), (rs, z0 - 0.012), (2.2 * rs, z0 + 0.002), (0, z0 + 0.004)])
    return revolve(bowl + symmetric(foot + stem + neck))


def _banana(p, rng):
    L, bend, rho, ridge = p["length"], p["bend"], p["radius"], p["ridges"]
    Ra = L / bend
    t = (1 - np.cos(np.linspace(0, np.pi, 90))) / 2
    a = bend * (t - 0.5)
    c = np.stack([Ra * np.sin(a), Ra * (1 - np.cos(a)), np.zeros_like(a)], -1)
    T = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1)
    N = np.stack([-T[:, 1], T[:, 0], np.zeros_like(a)], -1)  # B × T with B = +z
    th = np.linspace(0, 2 * np.pi, 32, endpoint=False)
    prof = rho * np.sqrt(np.clip(1 - np.abs(2 * t - 1) ** 3.5, 0, 1))
    radius = prof[:, None] * (1 + ridge * np.cos(5 * th))[None]
    return manifold_from_arrays(
        *tube(c, N, np.tile([0.0, 0.0, 1.0], (len(t), 1)), radius, closed=False, around=32)
    )


def _capsule(p, rng):
    CrossSection, _ = manifold_api()
    r, L = p["radius"], p["length"]
    cs = CrossSection.square((2 * r, L - 2 * r)).translate((-r, r))
    cs = cs + CrossSection.circle(r, 32).translate((0, r)) + CrossSection.circle(r, 32).translate((0, L - r))
    return revolve(cs).rotate((0.0, 90.0, 0.0))


def _mallet(p, rng):
    CrossSection, _ = manifold_api()
    rh, Lh, Rh, Lhead = p["handle_radius"], p["handle_length"], p["head_radius"], p["head_length"]
    f = 0.004
    head = symmetric(
        polygon(
            [
                (0, 0),
                *arc(Rh - f, f, f, -math.pi / 2, 0),
                *arc(Rh - f, Lhead - f, f, 0, math.pi / 2),
                (0, Lhead),
            ]
        )
    )
    head = revolve(head, 5_000).translate((0, 0, -Lhead / 2)).rotate((90.0, 0.0, 0.0))
    grip = CrossSection.square((2 * rh, Lh - rh)).translate((-rh, 0)) + CrossSection.circle(rh, 32).translate(
        (0, Lh - rh)
    )
    handle = revolve(grip, 4_000).rotate((0.0, 90.0, 0.0))
    return weld(head + handle)


# -- registry -------------------------------------------------------------------------------
_WOOD = ((0.62, 0.45, 0.28), (0.75, 0.6, 0.4), (0.45, 0.3, 0.18))
_BRIGHT = ((0.8, 0.15, 0.12), (0.15, 0.35, 0.75), (0.2, 0.6, 0.3), (0.95, 0.75, 0.15), (0.55, 0.25, 0.6))
_CERAMIC = ((0.92, 0.9, 0.85), (0.3, 0.45, 0.7), (0.75, 0.3, 0.25), (0.35, 0.35, 0.38))
_GLASS = ((0.75, 0.85, 0.9), (0.55, 0.7, 0.55), (0.85, 0.8, 0.7))
_FRUIT = ((0.9, 0.5, 0.1), (0.75, 0.1, 0.1), (0.5, 0.7, 0.15), (0.95, 0.85, 0.3), (0.45, 0.15, 0.35))

_LOOK = {
    "bright": (_BRIGHT, ("bands", "spots")),
    "carton": (_BRIGHT, ("checker", "bands", "spots")),
    "label": (_BRIGHT, ("label", "bands")),
    "glass": (_GLASS, ("bands", "spots")),
    "ceramic": (_CERAMIC, ("bands", "spots")),
    "fruit": (_FRUIT, ("spots",)),
    "wood": (_WOOD, ("bands", "spots")),
}
#: Palette of user meshes that come without colours (:func:`gshoi.data.user_mesh.load_user_mesh`).
USER_PALETTE = _BRIGHT + _CERAMIC


def _family(name, description, genus, axis, extents, look, build, **params) -> Family:
    """Registry entry; ``params`` maps a name to ``(lo, hi, doc[, unit[, integer]])``."""
    palette, patterns = _LOOK[look]
    return Family(
        name,
        description,
        {k: Param(*v) for k, v in params.items()},
        genus,
        extents,
        axis,
        palette,
        patterns,
        build,
    )


_REV, _BOX = "revolution", "bbox"
FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        _family(
            "box", "a closed carton (tea box, phone box)", 0, _BOX,
            ((0.04, 0.12), (0.03, 0.09), (0.05, 0.16)), "carton", _box,
            x=(0.04, 0.12, "side along x"), y=(0.03, 0.09, "side along y"), z=(0.05, 0.16, "height"),
        ),
        _family(
            "can", "a food or soda can with rounded rims", 0, _REV,
            ((0.05, 0.09), (0.05, 0.09), (0.06, 0.16)), "label", _can,
            radius=(0.025, 0.045, "radius"), height=(0.06, 0.16, "height"),
            bevel=(0.002, 0.004, "rim fillet radius"),
        ),
        _family(
            "bottle", "a capped bottle: body, cosine shoulder, neck, cap", 0, _REV,
            ((0.05, 0.08), (0.05, 0.08), (0.117, 0.26)), "label", _bottle,
            radius=(0.025, 0.04, "body radius"), body=(0.07, 0.15, "body height"),
            shoulder=(0.02, 0.05, "shoulder height"), neck_radius=(0.009, 0.015, "neck radius"),
            neck=(0.015, 0.04, "neck height"), cap=(0.012, 0.02, "cap height (cap radius: neck + 1.5 mm)"),
        ),
        _family(
            "mug", "a mug with a swept-tube D handle (genus 1)", 1, _REV,
            ((0.1, 0.136), (0.07, 0.094), (0.08, 0.11)), "ceramic", _mug,
            radius=(0.035, 0.047, "outer body radius"), height=(0.08, 0.11, "height"),
            wall=(0.003, 0.005, "wall thickness"), bottom=(0.006, 0.01, "bottom thickness"),
            handle_radius=(0.005, 0.007, "handle tube radius"),
            handle_height=(0.45, 0.65, "handle loop height / mug height", "1"),
            handle_reach=(0.025, 0.035, "reach of the handle centre-line beyond the body"),
        ),
        _family(
            "bowl", "an elliptic bowl with a flat base", 0, _REV,
            ((0.11, 0.18), (0.11, 0.18), (0.04, 0.075)), "ceramic", _bowl,
            radius=(0.055, 0.09, "rim radius"), depth=(0.04, 0.075, "height"),
            wall=(0.003, 0.005, "wall thickness"), base=(0.3, 0.5, "flat base radius / rim radius", "1"),
        ),
        _family(
            "cup", "a tapered tumbler or paper cup with a rolled rim", 0, _REV,
            ((0.066, 0.096), (0.066, 0.096), (0.08, 0.12)), "label", _cup,
            top_radius=(0.032, 0.045, "rim radius"), taper=(0.65, 0.9, "base radius / rim radius", "1"),
            height=(0.08, 0.12, "height"), wall=(0.002, 0.004, "wall thickness"),
        ),
        _family(
            "sphere", "a ball", 0, _BOX,
            ((0.04, 0.1), (0.04, 0.1), (0.04, 0.1)), "bright", _sphere,
            radius=(0.02, 0.05, "radius"),
        ),
        _family(
            "fruit", "a bumpy, lobed, dimpled fruit (orange, apple, pumpkin-like)", 0, _BOX,
            ((0.058, 0.115), (0.058, 0.115), (0.044, 0.12)), "fruit", _fruit,
            radius=(0.03, 0.05, "mean radius"), squash=(0.8, 1.05, "z scale", "1"),
            bumps=(0.03, 0.08, "relative bump amplitude", "1"), lobes=(0, 7, "number of lobes", "1", True),
            lobe_depth=(0.0, 0.06, "relative lobe amplitude", "1"),
            dimple=(0.0, 0.08, "relative depth of the stem dimple", "1"),
        ),
        _family(
            "ellipsoid", "an egg, potato or stone-like ellipsoid lying on its long axis", 0, _BOX,
            ((0.06, 0.12), (0.036, 0.12), (0.0198, 0.12)), "fruit", _ellipsoid,
            a=(0.03, 0.06, "x semi-axis"), b_over_a=(0.6, 1.0, "y / x semi-axis", "1"),
            c_over_b=(0.55, 1.0, "z / y semi-axis", "1"),
        ),
        _family(
            "torus", "a ring or bracelet lying flat (genus 1)", 1, _REV,
            ((0.062, 0.118), (0.062, 0.118), (0.012, 0.028)), "bright", _torus,
            major_radius=(0.025, 0.045, "centre-line radius"), tube_radius=(0.006, 0.014, "tube radius"),
        ),
        _family(
            "cone", "a cone with a rounded tip standing on its base", 0, _REV,
            ((0.05, 0.1), (0.05, 0.1), (0.06, 0.15)), "bright", _cone,
            radius=(0.025, 0.05, "base radius"), height=(0.06, 0.15, "height"),
            tip_radius=(0.002, 0.006, "tip rounding radius"),
        ),
        _family(
            "book", "a book or slab lying flat, rounded corners", 0, _BOX,
            ((0.12, 0.22), (0.09, 0.16), (0.012, 0.05)), "carton", _book,
            width=(0.12, 0.22, "x"), depth=(0.09, 0.16, "y"), thickness=(0.012, 0.05, "z"),
            corner=(0.001, 0.004, "corner radius"),
        ),
        _family(
            "wine_glass", "a stemmed glass: foot, solid stem, thin-walled bowl", 0, _REV,
            ((0.07, 0.09), (0.07, 0.09), (0.123, 0.195)), "glass", _wine_glass,
            foot_radius=(0.028, 0.04, "foot radius"), foot_thickness=(0.003, 0.005, "foot thickness"),
            stem_radius=(0.0035, 0.005, "stem radius"), stem_height=(0.05, 0.09, "stem height"),
            bowl_radius=(0.035, 0.045, "widest bowl radius"), bowl_height=(0.07, 0.1, "bowl height"),
            wall=(0.002, 0.003, "bowl wall"), rim=(0.75, 0.95, "rim radius / bowl radius", "1"),
        ),
        _family(
            "banana", "a curved, tapered, five-ridged capsule lying on its side", 0, _BOX,
            ((0.14, 0.22), (0.033, 0.06), (0.03, 0.042)), "fruit", _banana,
            length=(0.15, 0.22, "centre-line arc length"), bend=(0.7, 1.3, "total bend", "rad"),
            radius=(0.015, 0.02, "largest radius"), ridges=(0.03, 0.08, "ridge amplitude", "1"),
        ),
        _family(
            "capsule", "a marker, torch or pill: cylinder with round ends, lying along x", 0, _BOX,
            ((0.08, 0.18), (0.016, 0.04), (0.016, 0.04)), "label", _capsule,
            radius=(0.008, 0.02, "radius"), length=(0.08, 0.18, "overall length"),
        ),
        _family(
            "mallet", "a wooden mallet lying on its side: cylindrical head, round-ended handle", 0, _BOX,
            ((0.162, 0.252), (0.07, 0.11), (0.044, 0.064)), "wood", _mallet,
            handle_radius=(0.01, 0.014, "handle radius"), handle_length=(0.14, 0.22, "head axis to grip end"),
            head_radius=(0.022, 0.032, "head radius"), head_length=(0.07, 0.11, "head length"),
        ),
    )
}  # fmt: skip


# -- public API -----------------------------------------------------------------------------
def object_id(family: str, seed: int) -> str:
    """``"mug-0003"``: the family and the seed (at least four digits)."""
    return f"{family}-{int(seed):04d}"


#: What an object id looks like (``family-NNNN``); :func:`parse_object_id` also checks the family.
OBJECT_ID_PATTERN = re.compile(r"([a-z_]+)-(\d+)")


def parse_object_id(oid: str) -> tuple[str, int]:
    """Inverse of :func:`object_id`: ``"wine_glass-0012"`` → ``("wine_glass", 12)``."""
    m = OBJECT_ID_PATTERN.fullmatch(oid)
    if m is None or m.group(1) not in FAMILIES:
        raise GshoiError(f"{oid!r} is not a procedural object id (family-NNNN, family in {sorted(FAMILIES)})")
    return m.group(1), int(m.group(2))


def _check_family(family: str) -> Family:
    if family not in FAMILIES:
        raise GshoiError(f"unknown object family {family!r}; choose one of {sorted(FAMILIES)}")
    return FAMILIES[family]


def make_object(family: str, seed: int = 0, *, params: dict[str, float] | None = None) -> trimesh.Trimesh:
    """A procedural object: ``family`` × ``seed`` → a watertight, coloured :class:`trimesh.Trimesh`.

    ``params`` overrides some or all sampled parameters (names of ``FAMILIES[family].params``);
    values outside the documented range are allowed but logged. The result's ``metadata``
    holds ``family``, ``seed``, ``id`` (``mug-0003``), ``params``, ``genus``, ``axis``,
    ``colour`` and ``generator_version`` (see :func:`object_meta`).
    """
    fam = _check_family(family)
    p = fam.sample(seed)
    for k, val in (params or {}).items():
        if k not in fam.params:
            raise GshoiError(f"{family} has no parameter {k!r}; its parameters are {sorted(fam.params)}")
        rng_k = fam.params[k]
        if not rng_k.lo <= val <= rng_k.hi:
            log.warning(
                "%s.%s = %g is outside the documented range [%g, %g]", family, k, val, rng_k.lo, rng_k.hi
            )
        p[k] = int(val) if rng_k.integer else float(val)
    m = fam.build(p, object_rng(family, seed, 1))
    out = m.to_mesh64()
    mesh = trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)
    mesh = trimesh.Trimesh(mesh.vertices, _flip_slivers(np.asarray(mesh.faces), mesh.vertices), process=False)
    oid = object_id(family, seed)
    _validate(mesh, oid, fam.genus)
    cx, cy = (0.0, 0.0) if fam.axis == "revolution" else mesh.bounds[:, :2].mean(0)
    mesh.apply_translation([-cx, -cy, -mesh.bounds[0, 2]])
    rgba, colour = paint_vertices(mesh.vertices, fam.palette, fam.patterns, object_rng(family, seed, 2))
    mesh.visual.vertex_colors = rgba
    mesh.metadata.update(
        family=family, seed=int(seed), id=oid, params=p, genus=fam.genus, axis=fam.axis,
        colour=colour, generator_version=GENERATOR_VERSION,
    )  # fmt: skip
    return mesh


def _flip_slivers(faces: np.ndarray, vertices: np.ndarray, min_height: float = 1e-7) -> np.ndarray:
    """Flip the long edge of each cap-shaped sliver (a vertex on its opposite edge; booleans leave a few).

    A triangle (a, b, c) with c on edge ab and its neighbour (b, a, d) become (c, a, d)
    and (d, b, c): same surface, no zero-area face, topology and winding kept.
    """
    F = faces.copy()
    for _ in range(3):
        t = vertices[F]
        e = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 1], t[:, 0] - t[:, 2]], 1)  # edges (0→1, 1→2, 2→0)
        lengths = np.linalg.norm(e, axis=-1)
        height = np.linalg.norm(np.cross(e[:, 0], -e[:, 2]), axis=-1) / np.maximum(lengths.max(1), 1e-30)
        bad = np.flatnonzero(height < min_height)
        if len(bad) == 0:
            break
        owner = {(int(F[f, k]), int(F[f, (k + 1) % 3])): f for f in range(len(F)) for k in range(3)}
        done: set[int] = set()
        for f in bad:
            if f in done:
                continue
            k = int(np.argmax(lengths[f]))
            a, b, c = (int(F[f, (k + i) % 3]) for i in range(3))
            g = owner.get((b, a))
            if g is None or g in done:
                continue
            d = next(int(v) for v in F[g] if v not in (a, b))
            F[f], F[g] = (c, a, d), (d, b, c)
            done.update((f, g))
    return F


def _validate(mesh: trimesh.Trimesh, oid: str, genus: int) -> None:
    """Fail loudly: closed, consistently wound, outward, expected genus, no zero-area faces, face budget."""
    problems = []
    if not mesh.is_watertight:
        problems.append("not watertight")
    if not mesh.is_winding_consistent:
        problems.append("inconsistent winding")
    if mesh.volume <= 0:
        problems.append(f"non-positive volume {mesh.volume:.3g} (faces point inward)")
    if mesh.euler_number != 2 - 2 * genus:
        problems.append(f"Euler characteristic {mesh.euler_number}, expected {2 - 2 * genus}")
    if not mesh.nondegenerate_faces().all():
        problems.append(f"{int((~mesh.nondegenerate_faces()).sum())} degenerate faces")
    if not MIN_FACES <= len(mesh.faces) <= MAX_FACES:
        problems.append(f"{len(mesh.faces)} faces, outside [{MIN_FACES}, {MAX_FACES}]")
    if problems:
        raise ObjectBuildError(
            f"object {oid} came out invalid ({'; '.join(problems)}); a bug in gshoi.data.families"
        )


def object_meta(mesh: trimesh.Trimesh) -> dict:
    """JSON-ready metadata of an object (procedural or user): id, family, params, sizes, colour."""
    md = dict(mesh.metadata)
    md.pop("file_path", None)
    md.update(
        n_vertices=len(mesh.vertices),
        n_faces=len(mesh.faces),
        extents_m=[round(float(x), 6) for x in mesh.extents],
        volume_m3=float(mesh.volume),
        watertight=bool(mesh.is_watertight),
    )
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in md.items() if k != "file_name"}


def make_library(families=None, seeds=range(3)) -> list[trimesh.Trimesh]:
    """Objects for every family in ``families`` (default: all) × every seed, in that order."""
    return [make_object(f, s) for f in (families or list(FAMILIES)) for s in seeds]


__all__ = [
    "FAMILIES",
    "GENERATOR_VERSION",
    "OBJECT_ID_PATTERN",
    "USER_PALETTE",
    "Family",
    "ObjectBuildError",
    "Param",
    "make_library",
    "make_object",
    "object_id",
    "object_meta",
    "object_rng",
    "parse_object_id",
]
