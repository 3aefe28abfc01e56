"""Two-sided penetration against analytic geometry: a 3 mm wall and a cylindrical "finger"."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gshoi.data.penetration import close_boundary_loops, two_sided_penetration
from gshoi.errors import GshoiError
from gshoi.mesh import MeshSDF

HALF = 0.0015  # the wall: 3 mm thick along x, 10 × 10 cm
R, SECTIONS, LENGTH = 0.008, 32, 0.06  # the finger: a closed 32-gon cylinder
R_IN = R * np.cos(np.pi / SECTIONS)  # distance from its axis to its flat sides


@pytest.fixture(scope="module")
def wall():
    mesh = trimesh.creation.box(extents=(2 * HALF, 0.1, 0.1))
    g = np.arange(-0.048, 0.0481, 0.002)  # includes 0
    y, z = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    samples = np.concatenate([np.stack([np.full_like(y, s * HALF), y, z], 1) for s in (-1.0, 1.0)])
    return mesh, samples  # samples: [4802, 3] on the two large faces


def _finger(axis: str) -> trimesh.Trimesh:
    """The cylinder along ``axis`` (x or y), centred at the origin, its sides split into ≤ 1 mm triangles."""
    cyl = trimesh.creation.cylinder(radius=R, height=LENGTH, sections=SECTIONS)  # along z
    rot = {"x": [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], "y": [[1, 0, 0], [0, 0, 1], [0, -1, 0]]}[axis]
    T = np.eye(4)
    T[:3, :3] = rot
    cyl.apply_transform(T)
    v, f = trimesh.remesh.subdivide_to_size(cyl.vertices, cyl.faces, max_edge=0.001)
    out = trimesh.Trimesh(v, f, process=True)
    assert out.is_watertight and out.is_winding_consistent
    return out


def _wall_depth(points: np.ndarray) -> np.ndarray:
    """Analytic depth inside the wall box (0 outside)."""
    inner = np.minimum.reduce(
        [HALF - np.abs(points[:, 0]), 0.05 - np.abs(points[:, 1]), 0.05 - np.abs(points[:, 2])]
    )
    return np.maximum(inner, 0.0)


def test_finger_through_a_thin_wall_is_caught_from_the_object_side(wall):
    mesh, samples = wall
    finger = _finger("x")  # through the wall, 30 mm out on each side
    r = two_sided_penetration(finger.vertices, finger.faces, mesh, samples)
    # Skin side: no skin vertex is deeper than half the wall, whatever the finger's size.
    assert r["skin_in_object_mm"] == pytest.approx(1e3 * _wall_depth(finger.vertices).max(), abs=1e-6)
    assert 0.0 < r["skin_in_object_mm"] <= 1e3 * HALF + 1e-9
    # Object side: the wall's samples on the finger's axis lie R_IN from its flat sides.
    assert r["object_in_hand_mm"] == pytest.approx(1e3 * R_IN, rel=1e-6)
    rho = np.linalg.norm(samples[:, 1:], axis=1)
    assert (rho < R_IN).sum() <= r["object_samples_inside"] <= (rho < R).sum()
    assert r["holes_closed"] == 0
    # MeshSDF built once gives the same answer.
    assert two_sided_penetration(finger.vertices, finger.faces, MeshSDF.of(mesh), samples) == r


def test_finger_resting_on_the_wall_gives_zero_both_ways_and_a_shallow_push_agrees(wall):
    mesh, samples = wall
    finger = _finger("y")  # lying along the wall
    v = finger.vertices + [HALF - finger.vertices[:, 0].min(), 0.0, 0.0]  # touching the +x face
    r = two_sided_penetration(v, finger.faces, mesh, samples)
    assert r["skin_in_object_mm"] < 1e-6 and r["object_in_hand_mm"] < 1e-6
    pushed = two_sided_penetration(v - [0.0005, 0.0, 0.0], finger.faces, mesh, samples)  # 0.5 mm in
    assert pushed["skin_in_object_mm"] == pytest.approx(0.5, abs=1e-6)
    # The wall's surface under the finger's lowest line is 0.5 mm from the skin (the sides next to
    # that line slope by at most 360° / 32, so its distance to them is 0.5 mm · cos(11.25°) or more).
    assert 0.5 * np.cos(2 * np.pi / SECTIONS) - 1e-6 <= pushed["object_in_hand_mm"] <= 0.5 + 1e-6


def test_an_open_skin_is_closed_before_the_inside_test(wall):
    mesh, samples = wall
    finger = _finger("x")
    closed = two_sided_penetration(finger.vertices, finger.faces, mesh, samples)
    cap = np.all(np.isclose(finger.vertices[finger.faces][:, :, 0], LENGTH / 2), axis=1)
    open_faces = finger.faces[~cap]
    V, F, holes = close_boundary_loops(finger.vertices, open_faces)
    assert holes == 1
    t = trimesh.Trimesh(V, F, process=False)
    assert t.is_watertight and t.is_winding_consistent
    assert np.allclose(V[-1], [LENGTH / 2, 0.0, 0.0], atol=1e-9)  # the cap's centre
    r = two_sided_penetration(finger.vertices, open_faces, mesh, samples)
    assert r["holes_closed"] == 1
    assert r["object_in_hand_mm"] == pytest.approx(closed["object_in_hand_mm"], rel=1e-9)
    assert r["skin_in_object_mm"] == closed["skin_in_object_mm"]


def test_bad_inputs_are_refused_by_name(wall):
    mesh, samples = wall
    finger = _finger("x")
    with pytest.raises(GshoiError, match="skin_vertices"):
        two_sided_penetration(finger.vertices[:, :2], finger.faces, mesh, samples)
    with pytest.raises(GshoiError, match="skin_faces"):
        two_sided_penetration(finger.vertices, finger.faces + len(finger.vertices), mesh, samples)
    with pytest.raises(GshoiError, match="object_samples"):
        two_sided_penetration(finger.vertices, finger.faces, mesh, samples * np.nan)
    with pytest.raises(GshoiError, match="MeshSDF"):
        two_sided_penetration(finger.vertices, finger.faces, "wall.obj", samples)
    bowtie = np.array([[0, 1, 2], [0, 3, 4]])  # two triangles sharing one vertex: not simple loops
    with pytest.raises(GshoiError, match="loops"):
        close_boundary_loops(np.random.default_rng(0).normal(size=(5, 3)), bowtie)
