"""The user-mesh solid check: sharp creases and fused handles load, self-intersection and overlap don't.

The check (``gshoi.data.user_mesh._overlapping``) is exact geometry: faces that pass through
each other (:func:`self_intersections`, checked against libigl's triangle–triangle test on
every pair) and closed parts nested in each other (winding numbers). The meshes here are
built with manifold3d booleans, whose results have no self-intersection by construction.
"""

from __future__ import annotations

import math

import manifold3d as mf
import numpy as np
import pytest
import trimesh

from gshoi.data.families import FAMILIES, make_object
from gshoi.data.user_mesh import load_user_mesh, self_intersections
from gshoi.errors import GshoiError
from gshoi.mesh import buried_fraction

# A teacup profile (r, z) in metres: base, outer wall, rim, inner wall, floor.
_CUP = [
    (0, 0),
    (0.035, 0),
    (0.04, 0.002),
    (0.045, 0.07),
    (0.043, 0.072),
    (0.041, 0.07),
    (0.036, 0.008),
    (0, 0.006),
]


def _trimesh(m: mf.Manifold) -> trimesh.Trimesh:
    g = m.to_mesh()
    return trimesh.Trimesh(np.asarray(g.vert_properties)[:, :3], np.asarray(g.tri_verts), process=False)


def teacup(handle_x: float = 0.064, tube: float = 0.003) -> trimesh.Trimesh:
    """A revolved cup with a torus handle fused on by a boolean union; the ring of radius 2 cm
    centred ``handle_x`` from the axis grazes the wall, so handle and cup meet at a shallow angle."""
    body = trimesh.creation.revolve(np.array(_CUP, float), sections=32)
    ring = trimesh.creation.torus(0.02, tube, major_sections=48, minor_sections=16)
    ring.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    ring.apply_translation([handle_x, 0, 0.035])
    return body.union(ring)


def _legacy_buried(m: trimesh.Trimesh) -> float:
    """The fraction the former check refused above 0.2 %: vertices pushed 0.1 % of the size out
    along their normals that land inside (up to 5000 vertices)."""
    off = 1e-3 * float(m.extents.max())
    return buried_fraction(m.vertices, m.faces, offset=off, stride=max(1, len(m.vertices) // 5000))[0]


def test_fused_teacup_loads_without_repair(tmp_path):
    cup = teacup()
    assert cup.is_watertight and cup.is_winding_consistent and cup.body_count == 1
    assert cup.euler_number == 0  # genus 1: the handle's hole
    assert _legacy_buried(cup) > 2e-3  # the false rejection this fixes
    cup.export(tmp_path / "teacup.stl")  # float32, unindexed: merged again on load
    m = load_user_mesh(tmp_path / "teacup.stl", repair="none")
    assert [n.split()[0] for n in m.metadata["repairs"]] == ["merged/removed"]  # STL's vertices, no repair
    assert m.metadata["genus"] == 1
    assert m.volume == pytest.approx(cup.volume, rel=1e-5)


def _notched_box(
    angle_deg: float = 3.0, depth: float = 0.035, edge: float = 0.003
) -> tuple[trimesh.Trimesh, float]:
    """An 8 × 5 × 5 cm box with a saw cut: a V groove of ``angle_deg`` opening, ``depth`` deep,
    across the top, remeshed to edges under ``edge``. Returns it and its analytic volume."""
    half = depth * math.tan(math.radians(angle_deg) / 2)
    wedge = mf.Manifold.extrude(mf.CrossSection([[(half, 0.0), (-half, 0.0), (0.0, -depth)]]), 0.07)
    wedge = wedge.translate([0, 0.025, 0]).rotate([90, 0, 0]).translate([0, 0.035, 0])
    box = mf.Manifold.cube([0.08, 0.05, 0.05], center=True)
    cut = _trimesh(box - wedge)
    fine = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(cut.vertices, cut.faces, edge))
    return fine, 0.08 * 0.05 * 0.05 - half * depth * 0.05


def test_sharp_concave_creases_load_without_repair(tmp_path):
    ell = [(0, 0), (0.08, 0), (0.08, 0.02), (0.02, 0.02), (0.02, 0.06), (0, 0.06)]
    L = _trimesh(mf.Manifold.extrude(mf.CrossSection([ell]), 0.03))
    L = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(L.vertices, L.faces, 0.004))
    L.export(tmp_path / "ell.ply")
    m = load_user_mesh(tmp_path / "ell.ply", repair="none")
    assert m.volume == pytest.approx((0.08 * 0.02 + 0.02 * 0.04) * 0.03, rel=1e-6)  # manifold: float32
    notched, volume = _notched_box()
    assert _legacy_buried(notched) > 2e-3  # the groove walls are 0.1 mm apart 1.9 mm above its bottom
    notched.export(tmp_path / "notched.obj")
    m = load_user_mesh(tmp_path / "notched.obj", repair="none")
    assert m.metadata["repairs"] == [] and m.volume == pytest.approx(volume, rel=1e-6)


def test_overlapping_boxes_in_one_mesh_are_refused(tmp_path):
    a = 0.05
    box = trimesh.creation.box((a, a, a))
    both = trimesh.util.concatenate([box, box.copy().apply_translation([a / 2, a / 3, a / 4])])
    assert len(self_intersections(both.vertices, both.faces)) > 0
    both.export(tmp_path / "pair.obj")
    with pytest.raises(GshoiError, match=r"overlapping closed parts.*repair='fix'"):
        load_user_mesh(tmp_path / "pair.obj", repair="none")
    with pytest.raises(GshoiError, match="repair='remesh'"):
        load_user_mesh(tmp_path / "pair.obj")
    m = load_user_mesh(tmp_path / "pair.obj", repair="remesh", resolution=40)
    union = 2 * a**3 - (a / 2) * (2 * a / 3) * (3 * a / 4)
    assert m.is_watertight and m.volume == pytest.approx(union, rel=0.03)
    # A box wholly inside another: no face crosses, the winding number finds it.
    nested = trimesh.util.concatenate([box, trimesh.creation.box((a / 2,) * 3)])
    assert len(self_intersections(nested.vertices, nested.faces)) == 0
    nested.export(tmp_path / "nested.ply")
    with pytest.raises(GshoiError, match="overlapping"):
        load_user_mesh(tmp_path / "nested.ply")
    # Wound inwards the inner box is a cavity: a valid hollow solid.
    cavity = trimesh.creation.box((a / 2,) * 3)
    cavity.invert()
    trimesh.util.concatenate([box, cavity]).export(tmp_path / "hollow.ply")
    m = load_user_mesh(tmp_path / "hollow.ply", repair="none")
    assert m.volume == pytest.approx(a**3 - (a / 2) ** 3, rel=1e-6) and m.body_count == 2


def test_surface_folded_through_itself_is_refused(tmp_path):
    ball = trimesh.creation.icosphere(3, 0.03)
    v = ball.vertices.copy()
    cap = v[:, 2] > 0.024
    v[cap, 2] -= 0.056  # the top cap pushed down through the bottom: one body, closed, wound the same
    folded = trimesh.Trimesh(v, ball.faces, process=False)
    assert folded.is_watertight and folded.is_winding_consistent and folded.volume > 0
    assert len(self_intersections(folded.vertices, folded.faces)) > 0
    folded.export(tmp_path / "folded.ply")
    with pytest.raises(GshoiError, match="self-intersecting"):
        load_user_mesh(tmp_path / "folded.ply", repair="none")
    with pytest.raises(GshoiError, match="self-intersection"):
        load_user_mesh(tmp_path / "folded.ply", repair="fix")
    # Pushed less far, the cap stays inside: a deep well, not a fold.
    v[cap, 2] += 0.02
    well = trimesh.Trimesh(v, ball.faces, process=False)
    assert len(self_intersections(well.vertices, well.faces)) == 0


def _igl_hit(A: np.ndarray, B: np.ndarray) -> bool:
    import igl

    return bool(igl.tri_tri_overlap_test_3d(*(x[None] for x in (*A, *B))))


def test_self_intersections_match_a_brute_force_reference():
    """Random triangles against libigl on every pair: apart, and in fans sharing one vertex
    (where a touch at the shared vertex is no crossing: the reference shrinks one face off it)."""
    rng = np.random.default_rng(3)
    n = 70
    centres = rng.uniform(0, 1, (n, 1, 3))
    V = (centres + rng.normal(0, 0.12, (n, 3, 3))).reshape(-1, 3)
    F = np.arange(3 * n).reshape(n, 3)
    got = {tuple(p) for p in self_intersections(V, F).tolist()}
    want = {(i, j) for i in range(n) for j in range(i + 1, n) if _igl_hit(V[F[i]], V[F[j]])}
    assert got == want and 10 < len(want) < n * (n - 1) // 4
    # Fans: 40 faces around vertex 0.
    W = np.concatenate([[[0.5, 0.5, 0.5]], rng.uniform(0, 1, (80, 3))])
    G = np.stack([np.zeros(40, int), np.arange(1, 81, 2), np.arange(2, 81, 2)], 1)
    got = {tuple(p) for p in self_intersections(W, G).tolist()}
    want = set()
    for i in range(40):
        for j in range(i + 1, 40):
            A = W[G[i]].copy()
            A[0] += 1e-6 * (A[1] + A[2] - 2 * A[0])  # off the shared vertex
            B = W[G[j]].copy()
            B[0] += 1e-6 * (B[1] + B[2] - 2 * B[0])
            if _igl_hit(A, W[G[j]]) or _igl_hit(W[G[i]], B):
                want.add((i, j))
    assert got == want and len(want) > 10


@pytest.mark.slow  # builds every family (~5 s)
def test_procedural_objects_have_no_self_intersection():
    for family in sorted(FAMILIES):
        m = make_object(family, 0)
        assert len(self_intersections(m.vertices, m.faces)) == 0, family
