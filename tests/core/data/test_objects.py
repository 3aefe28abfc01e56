"""Procedural object families and user-mesh loading: closed, real-sized, coloured, reproducible."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from gshoi.data.families import (
    FAMILIES,
    MAX_FACES,
    MIN_FACES,
    make_object,
    object_id,
    object_meta,
    parse_object_id,
)
from gshoi.data.user_mesh import iter_user_meshes, load_user_mesh
from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.mesh import buried_fraction, winding_number

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def library() -> dict[tuple[str, int], trimesh.Trimesh]:
    return {(f, s): make_object(f, s) for f in FAMILIES for s in SEEDS}


def test_registry_is_large_enough_and_documented():
    assert len(FAMILIES) >= 12
    for name, fam in FAMILIES.items():
        assert fam.name == name and fam.description and fam.params
        for p in fam.params.values():
            assert p.lo <= p.hi and p.doc
        assert fam.axis in ("revolution", "bbox") and fam.genus in (0, 1)
        assert all(lo < hi for lo, hi in fam.extents)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_family_instances_are_valid_solids(library, family):
    fam = FAMILIES[family]
    lo, hi = np.array(fam.extents).T
    for seed in SEEDS:
        m = library[family, seed]
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0, m.metadata["id"]
        assert m.euler_number == 2 - 2 * fam.genus  # χ = 2 − 2·genus
        assert len(m.split(only_watertight=True)) == 1  # one body
        assert MIN_FACES <= len(m.faces) <= MAX_FACES
        assert m.nondegenerate_faces().all()
        assert abs(m.bounds[0, 2]) < 1e-12  # resting on z = 0
        if fam.axis == "bbox":
            np.testing.assert_allclose(m.bounds[:, :2].mean(0), 0.0, atol=1e-9)
        # Sizes: inside the documented envelope (polygons under-fill circles by < 2 %).
        assert np.all(m.extents >= 0.98 * lo) and np.all(m.extents <= hi * 1.001), (m.extents, fam.extents)
        for k, v in m.metadata["params"].items():
            assert fam.params[k].lo <= v <= fam.params[k].hi
        # Colours: per vertex, with visible texture.
        c = np.asarray(m.visual.vertex_colors)
        assert c.shape == (len(m.vertices), 4) and (c[:, 3] == 255).all()
        assert c[:, :3].astype(float).std(0).max() > 12.0
        assert m.metadata["id"] == object_id(family, seed) and m.metadata["family"] == family


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_no_self_intersection(library, family):
    m = library[family, 0]
    frac, buried = buried_fraction(m.vertices, m.faces, offset=3e-4)
    assert frac == 0.0, f"{len(buried)} vertices of {family}-0 lie inside the solid"


@pytest.mark.parametrize("family", ["mug", "mallet", "bowl", "cup", "wine_glass", "book"])
def test_boolean_and_offset_families_build_over_many_seeds(family):
    """Regression (manifold3d 4): a mug's handle junction left needle faces and a bowl's
    cavity pole stayed open at x ~ 1e-19; every seed must build, and no vertex is buried."""
    for seed in range(30):
        m = make_object(family, seed)  # raises ObjectBuildError on degenerate faces / bad topology
        assert m.nondegenerate_faces().all(), m.metadata["id"]
        if seed % 10 == 0:
            assert buried_fraction(m.vertices, m.faces, offset=3e-4)[0] == 0.0, m.metadata["id"]


def test_deterministic_per_seed_and_varied_across_seeds():
    a, b = make_object("mug", 7), make_object("mug", 7)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.visual.vertex_colors, b.visual.vertex_colors)
    c = make_object("mug", 8)
    assert a.metadata["params"] != c.metadata["params"]
    # Streams are per family: the same seed in two families draws unrelated fractions.
    u = [(v - FAMILIES["can"].params[k].lo) for k, v in make_object("can", 7).metadata["params"].items()]
    w = [(v - FAMILIES["cone"].params[k].lo) for k, v in make_object("cone", 7).metadata["params"].items()]
    assert u != w


def test_analytic_volumes():
    box = make_object("box", 3)
    p = box.metadata["params"]
    assert box.volume == pytest.approx(p["x"] * p["y"] * p["z"], rel=1e-9)
    np.testing.assert_allclose(box.extents, [p["x"], p["y"], p["z"]], rtol=1e-9)
    sph = make_object("sphere", 4)
    assert sph.volume == pytest.approx(4 / 3 * math.pi * sph.metadata["params"]["radius"] ** 3, rel=5e-3)
    ell = make_object("ellipsoid", 5).metadata["params"]
    a, b = ell["a"], ell["a"] * ell["b_over_a"]
    expect = 4 / 3 * math.pi * a * b * b * ell["c_over_b"]
    assert make_object("ellipsoid", 5).volume == pytest.approx(expect, rel=5e-3)
    tor = make_object("torus", 6)
    R, r = tor.metadata["params"]["major_radius"], tor.metadata["params"]["tube_radius"]
    assert tor.volume == pytest.approx(2 * math.pi**2 * R * r * r, rel=1e-2)
    book = make_object("book", 1)
    q = book.metadata["params"]
    rc = q["corner"]  # rounded-rectangle slab: (w·d − (4 − π)·rc²)·t
    expect = (q["width"] * q["depth"] - (4 - math.pi) * rc**2) * q["thickness"]
    assert book.volume == pytest.approx(expect, rel=2e-3)


def _inside(m: trimesh.Trimesh, pts) -> np.ndarray:
    return winding_number(m.vertices, m.faces, np.asarray(pts, dtype=float)) > 0.5


@pytest.mark.parametrize("seed", SEEDS)
def test_mug_has_a_solid_handle_hollow_body_and_axis_on_z(seed):
    m = make_object("mug", seed)
    p = m.metadata["params"]
    R, H, w, bt, tr = p["radius"], p["height"], p["wall"], p["bottom"], p["handle_radius"]
    # The handle-free side (x < 0) is the body: its radius is R about the z axis.
    assert -m.bounds[0, 0] == pytest.approx(R, rel=5e-3)
    assert m.bounds[1, 1] == pytest.approx(R, rel=5e-3)
    far = R + p["handle_reach"]  # the handle centre-line's outermost point, at 0.52 H
    checks = {
        (far, 0, 0.52 * H): True,  # in the handle tube
        (far + 1.3 * tr, 0, 0.52 * H): False,  # just outside it
        (far - 1.3 * tr, 0, 0.52 * H): False,  # in the finger hole
        (0, 0, 0.5 * H): False,  # in the cavity
        (-(R - w / 2), 0, 0.5 * H): True,  # in the wall
        (0, 0, bt / 2): True,  # in the bottom
    }
    got = _inside(m, list(checks))
    assert got.tolist() == list(checks.values())


def test_wine_glass_stem_is_solid_and_bowl_hollow():
    for seed in SEEDS:
        m = make_object("wine_glass", seed)
        p = m.metadata["params"]
        z_stem = p["foot_thickness"] + 0.5 * p["stem_height"]
        z_bowl = p["foot_thickness"] + p["stem_height"] + 0.7 * p["bowl_height"]
        rs = p["stem_radius"]
        pts = [(0, 0, z_stem), (0.7 * rs, 0, z_stem), (1.3 * rs + 5e-4, 0, z_stem), (0, 0, z_bowl)]
        assert _inside(m, pts).tolist() == [True, True, False, False]
        assert p["stem_radius"] * 2 >= 0.007  # a real solid, at least 7 mm thick


def test_overrides_ids_and_errors(caplog):
    m = make_object("can", 2, params={"radius": 0.03, "height": 0.1})
    assert m.metadata["params"]["radius"] == 0.03
    assert m.extents[2] == pytest.approx(0.1, abs=1e-7)  # 2-D sections pass through float32
    make_object("can", 2, params={"radius": 0.05})  # outside the range: built, but logged
    assert "outside the documented range" in caplog.text
    with pytest.raises(GshoiError, match="no parameter"):
        make_object("can", 0, params={"colour": 1.0})
    with pytest.raises(GshoiError, match="unknown object family"):
        make_object("teapot", 0)
    assert parse_object_id("wine_glass-0012") == ("wine_glass", 12)
    assert object_id("mug", 3) == "mug-0003"
    with pytest.raises(GshoiError):
        parse_object_id("teapot-0001")
    meta = object_meta(m)
    import json

    back = json.loads(json.dumps(meta))
    assert back["id"] == "can-0002" and back["watertight"] and back["n_faces"] == len(m.faces)


# -- user meshes ---------------------------------------------------------------------------------
def _holed_sphere_mm(path, r=40.0):
    s = trimesh.creation.icosphere(subdivisions=4, radius=r)
    keep = s.triangles_center[:, 2] < 0.8 * r
    trimesh.Trimesh(s.vertices, s.faces[keep]).export(path)  # STL: unindexed triangles
    return s


def test_user_mesh_with_a_hole_is_capped_rescaled_and_placed(tmp_path):
    r = 40.0
    full = _holed_sphere_mm(tmp_path / "ball.stl", r)
    m = load_user_mesh(tmp_path / "ball.stl", rescale="auto")
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert any("capped 1 hole" in n for n in m.metadata["repairs"])
    assert m.metadata["scale"] == 0.001 and m.metadata["id"] == "user-ball"
    h = 0.2 * r  # the removed cap: a flat cut at 0.8 r (the fan cap is nearly flat)
    cap = math.pi * h * h * (3 * r - h) / 3
    expect = (full.volume - cap) * 1e-9
    assert m.volume == pytest.approx(expect, rel=1e-2)
    assert abs(m.bounds[0, 2]) < 1e-12 and np.allclose(m.bounds[:, :2].mean(0), 0, atol=1e-12)
    assert m.metadata["colour"]["procedural"] and np.asarray(m.visual.vertex_colors)[:, :3].std() > 1
    with pytest.raises(GshoiError, match="repair='fix'"):
        load_user_mesh(tmp_path / "ball.stl", repair="none")


def test_user_mesh_keeps_colours_and_scales(tmp_path):
    obj = make_object("bottle", 1)
    obj.export(tmp_path / "bottle.ply")
    m = load_user_mesh(tmp_path / "bottle.ply")
    assert m.metadata["repairs"] == [] and not m.metadata["colour"]["procedural"]
    assert m.volume == pytest.approx(obj.volume, rel=1e-6)
    assert (
        np.abs(
            np.asarray(m.visual.vertex_colors, int).mean(0) - np.asarray(obj.visual.vertex_colors).mean(0)
        ).max()
        < 1
    )
    big = load_user_mesh(tmp_path / "bottle.ply", rescale=2.0)
    np.testing.assert_allclose(big.extents, 2 * m.extents, rtol=1e-9)
    with pytest.raises(GshoiError, match="rescale"):
        load_user_mesh(tmp_path / "bottle.ply", rescale="huge")


def test_glb_scene_overlapping_parts_need_remesh(tmp_path):
    R, d = 0.03, 0.03
    a = trimesh.creation.icosphere(4, R)
    b = trimesh.creation.icosphere(4, R).apply_translation([d, 0, 0])
    trimesh.Scene([a, b]).export(tmp_path / "pair.glb")
    with pytest.raises(GshoiError, match="remesh"):
        load_user_mesh(tmp_path / "pair.glb")
    m = load_user_mesh(tmp_path / "pair.glb", repair="remesh", resolution=48)
    assert m.is_watertight and m.volume > 0 and len(m.split()) == 1
    lens = math.pi * (4 * R + d) * (2 * R - d) ** 2 / 12  # the two balls' overlap
    assert m.volume == pytest.approx(2 * a.volume - lens * a.volume / (4 / 3 * math.pi * R**3), rel=0.03)
    assert any("voxel-remeshed" in n for n in m.metadata["repairs"])
    # Separate parts are fine as they are: a scene of two boxes is concatenated.
    trimesh.Scene(
        [trimesh.creation.box((0.05,) * 3), trimesh.creation.box((0.05,) * 3).apply_translation([0.1, 0, 0])]
    ).export(tmp_path / "boxes.glb")
    two = load_user_mesh(tmp_path / "boxes.glb")
    assert two.volume == pytest.approx(2 * 0.05**3, rel=1e-6) and two.body_count == 2


def test_garbage_degenerate_and_missing_files(tmp_path):
    (tmp_path / "junk.obj").write_bytes(b"\x00\x01garbage\xff" * 50)
    with pytest.raises(FileFormatError):
        load_user_mesh(tmp_path / "junk.obj")
    (tmp_path / "empty.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(GshoiError):
        load_user_mesh(tmp_path / "empty.ply")
    quad = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], [[0, 1, 2], [0, 2, 3]])
    quad.export(tmp_path / "quad.obj")
    with pytest.raises(GshoiError, match="degenerate"):
        load_user_mesh(tmp_path / "quad.obj")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(FileFormatError, match="unsupported"):
        load_user_mesh(tmp_path / "notes.txt")
    with pytest.raises(MissingFileError):
        load_user_mesh(tmp_path / "nope.obj")
    with pytest.raises(GshoiError, match="repair"):
        load_user_mesh(tmp_path / "quad.obj", repair="maybe")


def test_iter_user_meshes(tmp_path):
    obj = make_object("cone", 0)
    obj.export(tmp_path / "cone.obj")
    obj.export(tmp_path / "cone.stl")
    (tmp_path / "bad.obj").write_bytes(b"\xff\xfe" * 10)
    (tmp_path / "readme.md").write_text("not a mesh")
    with pytest.raises(FileFormatError):
        list(iter_user_meshes(tmp_path))
    meshes = list(iter_user_meshes(tmp_path, on_error="skip"))
    assert [m.metadata["id"] for m in meshes] == ["user-cone", "user-cone_stl"]
    assert all(m.is_watertight for m in meshes)
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingFileError, match="no mesh files"):
        list(iter_user_meshes(tmp_path / "empty"))
    with pytest.raises(MissingFileError):
        list(iter_user_meshes(tmp_path / "absent"))


def test_textured_glb_becomes_vertex_colours(tmp_path):
    from PIL import Image

    m = trimesh.creation.box((0.05, 0.05, 0.05)).subdivide().subdivide()
    uv = (m.vertices[:, :2] - m.vertices[:, :2].min(0)) / np.ptp(m.vertices[:, :2], 0)
    half = np.array([[255, 0, 0], [0, 0, 255]], np.uint8)[:, None].repeat(8, 0).repeat(16, 1)  # red top, blue
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(half))
    m.export(tmp_path / "tex.glb")
    u = load_user_mesh(tmp_path / "tex.glb")
    c = np.asarray(u.visual.vertex_colors)[:, :3]
    assert u.is_watertight and not u.metadata["colour"]["procedural"]
    assert {tuple(x) for x in np.unique(c, axis=0)} == {(255, 0, 0), (0, 0, 255)}
