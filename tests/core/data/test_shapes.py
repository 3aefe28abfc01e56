"""Basic test objects: closed, real-sized, coloured, correct topology."""

from __future__ import annotations

import numpy as np
import pytest

from gshoi.data.shapes import BASIC_SHAPES, make_shape
from gshoi.errors import GshoiError

# Euler characteristic χ = 2 − 2·genus: the torus and the mug (one handle) have genus 1.
GENUS = {"box": 0, "cylinder": 0, "sphere": 0, "torus": 1, "mug": 1}


@pytest.mark.parametrize("name", BASIC_SHAPES)
def test_shapes_are_closed_real_sized_and_coloured(name):
    m = make_shape(name)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert m.euler_number == 2 - 2 * GENUS[name]
    assert abs(m.bounds[0, 2]) < 1e-9  # resting on z = 0
    assert 0.01 < m.extents.max() < 0.2  # graspable, metres
    c = np.asarray(m.visual.vertex_colors)
    assert c.shape == (len(m.vertices), 4) and c[:, :3].std() > 1.0  # some texture


def test_known_volumes_and_scale():
    can = make_shape("cylinder")
    # A 64-gon prism slightly under-fills the circle: π r² h · (sin(2π/64)·64 / 2π).
    expect = np.pi * 0.033**2 * 0.122 * (np.sin(2 * np.pi / 64) * 64 / (2 * np.pi))
    assert abs(can.volume - expect) / expect < 1e-6
    big = make_shape("box", scale=2.0)
    assert abs(big.volume - 8 * make_shape("box").volume) < 1e-9
    with pytest.raises(GshoiError, match="unknown shape"):
        make_shape("teapot")


# -- the mesh toolkit the procedural families build on ---------------------------------------------
def _tm(m):
    import trimesh

    out = m.to_mesh64()
    return trimesh.Trimesh(np.asarray(out.vert_properties)[:, :3], np.asarray(out.tri_verts), process=True)


def test_revolve_and_shell_give_analytic_volumes():
    from gshoi.data.shapes import polygon, revolve, shell, symmetric

    R, H, w = 0.04, 0.1, 0.004
    section = symmetric(polygon([(0, 0), (R, 0), (R, H), (0, H)]))
    can = _tm(revolve(section))
    assert can.is_watertight and can.euler_number == 2
    assert can.volume == pytest.approx(np.pi * R * R * H, rel=5e-3)
    cup = _tm(revolve(shell(section, w, H, R)))
    # Walls and bottom of thickness w; the offset rounds the inner bottom edge (radius w).
    expect = np.pi * (R * R - (R - w) ** 2) * (H - w) + np.pi * R * R * w
    assert cup.is_watertight and cup.volume == pytest.approx(expect, rel=1e-2)
    assert 2000 <= len(cup.faces) <= 20000


def test_tube_sweeps_closed_and_open_solids():
    from gshoi.data.shapes import manifold_from_arrays, tube

    Rl, r, n, m = 0.04, 0.008, 96, 24
    phi = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c = np.stack([Rl * np.cos(phi), Rl * np.sin(phi), np.zeros(n)], -1)
    T = np.stack([-np.sin(phi), np.cos(phi), np.zeros(n)], -1)
    B = np.tile([0.0, 0.0, 1.0], (n, 1))
    N = np.cross(B, T)
    ring = _tm(manifold_from_arrays(*tube(c, N, B, r, closed=True, around=m)))
    # Polygonal torus: the m-gon's area times the n-gon centre-line's length (Pappus).
    area = 0.5 * m * r * r * np.sin(2 * np.pi / m)
    assert ring.euler_number == 0 and ring.volume == pytest.approx(
        area * 2 * n * Rl * np.sin(np.pi / n), rel=2e-3
    )
    t = np.linspace(0, 1, 60)
    c = np.stack([0.1 * t, np.zeros_like(t), np.zeros_like(t)], -1)
    T = np.tile([1.0, 0.0, 0.0], (60, 1))
    B = np.tile([0.0, 0.0, 1.0], (60, 1))
    rod = _tm(
        manifold_from_arrays(*tube(c, np.cross(B, T), B, 0.01 * np.sin(np.pi * t), closed=False, around=m))
    )
    assert rod.is_watertight and rod.euler_number == 2 and rod.volume > 0


def test_paint_vertices_is_seeded_and_checked():
    from gshoi.data.shapes import paint_vertices

    v = np.random.default_rng(0).uniform(-0.05, 0.05, (500, 3))
    a, info = paint_vertices(v, [(0.8, 0.2, 0.1)], ("bands", "spots"), np.random.default_rng(3))
    b, _ = paint_vertices(v, [(0.8, 0.2, 0.1)], ("bands", "spots"), np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and a.shape == (500, 4) and a[:, :3].std() > 10
    assert set(info["patterns"]) <= {"bands", "spots"}
    with pytest.raises(GshoiError, match="pattern"):
        paint_vertices(v, [(0.5, 0.5, 0.5)], ("plaid",), np.random.default_rng(0))
