"""Object specs: shape:NAME, FAMILY-NNNN and mesh paths, parsed and loaded the same way everywhere."""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from helpers import REPO_ROOT

from gshoi.data.families import make_object
from gshoi.data.object_spec import ObjectSpec, ObjectSpecError, load_object_mesh, parse_object_spec
from gshoi.data.shapes import make_shape
from gshoi.errors import GshoiError, MissingFileError


def _same(a: trimesh.Trimesh, b: trimesh.Trimesh) -> None:
    for attr in ("vertices", "faces", "visual.vertex_colors"):
        x, y = (np.asarray(m.visual.vertex_colors if "." in attr else getattr(m, attr)) for m in (a, b))
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def test_shape_form():
    s = parse_object_spec("shape:cylinder")
    assert s == ObjectSpec("shape", "cylinder") and s.label == "cylinder" and str(s) == "shape:cylinder"
    _same(load_object_mesh(s), make_shape("cylinder"))
    _same(load_object_mesh("shape:mug"), make_shape("mug"))


@pytest.mark.parametrize(
    ("text", "family", "seed"), [("mug-0003", "mug", 3), ("wine_glass-12", "wine_glass", 12)]
)
def test_family_instance_form(text, family, seed):
    s = parse_object_spec(text)
    assert (s.kind, s.name, s.seed, s.path) == ("family", family, seed, None)
    assert s.label == f"{family}-{seed:04d}" and parse_object_spec(str(s)) == s


def test_family_instance_round_trip_equals_make_object():
    m = load_object_mesh("mug-0003")
    ref = make_object("mug", 3)
    _same(m, ref)
    assert m.metadata == ref.metadata


def test_file_form_keeps_the_file_frame(tmp_path):
    ref = make_object("mug", 3)  # a revolution-axis object: its bounding box is not centred on z
    d = tmp_path / "objects" / "mug-0003"
    d.mkdir(parents=True)
    ref.export(d / "mesh.obj")
    ref.export(tmp_path / "my cup.ply")
    s = parse_object_spec(str(d / "mesh.obj"))
    assert s.kind == "file" and s.path == d / "mesh.obj" and s.label == "mug-0003" and s.seed is None
    assert parse_object_spec(tmp_path / "my cup.ply").name == "my cup"
    m = load_object_mesh(s)
    assert m.is_watertight and len(m.faces) == len(ref.faces)
    np.testing.assert_allclose(m.bounds, ref.bounds, atol=1e-6)  # the dataset's frame, not re-centred
    assert abs(ref.bounds[:, 0].mean()) > 1e-3
    placed = load_object_mesh(s, place=True)
    np.testing.assert_allclose(placed.bounds[:, :2].mean(0), 0.0, atol=1e-9)
    assert m.metadata["family"] == "user" and m.metadata["source"] == str(d / "mesh.obj")


def test_missing_file_and_bad_repair(tmp_path):
    for text in (str(tmp_path / "nope.obj"), "nope.stl", "./nope"):
        assert parse_object_spec(text).kind == "file"
        with pytest.raises(MissingFileError, match="does not exist"):
            load_object_mesh(text)
    with pytest.raises(GshoiError, match="repair must be one of"):
        load_object_mesh("shape:box", repair="glue")


def test_bare_shape_name_is_deprecated_but_works(caplog):
    with caplog.at_level(logging.WARNING, logger="gshoi.data.object_spec"):
        s = parse_object_spec("cylinder")
    assert s == ObjectSpec("shape", "cylinder")
    warned = [r for r in caplog.records if r.name.endswith("object_spec") and r.levelno >= logging.WARNING]
    assert len(warned) == 1 and "deprecated" in warned[0].getMessage()
    assert "'shape:cylinder'" in warned[0].getMessage()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="gshoi.data.object_spec"):
        parse_object_spec("shape:cylinder")
    assert not caplog.records


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("teapot", "unknown object 'teapot'"),
        ("can", "did you mean 'can-0000'"),
        ("shape:teapot", "unknown shape 'teapot'"),
        ("teapot-0001", "unknown object family 'teapot'"),
        ("", "empty"),
        ("Mug-0003", "unknown object"),
    ],
)
def test_bad_specs_name_the_forms_and_the_names(text, match):
    with pytest.raises(ObjectSpecError, match=match) as info:
        parse_object_spec(text)
    assert isinstance(info.value, GshoiError)
    msg = str(info.value)
    for needle in ("shape:NAME", "FAMILY-NNNN", "PATH", "cylinder", "torus", "wine_glass", ".obj"):
        assert needle in msg, needle


def test_sim_loader_uses_the_spec(tmp_path):
    from sim.objects import load_mesh

    mesh, name, source = load_mesh("box-0002")
    assert name == "box-0002" and source is None
    _same(mesh, make_object("box", 2))
    mesh, name, source = load_mesh("shape:torus")
    assert name == "torus" and source is None
    path = tmp_path / "ring.stl"
    make_shape("torus").export(path)
    mesh, name, source = load_mesh(str(path))
    assert name == "ring" and source == path and mesh.is_watertight
    with pytest.raises(ObjectSpecError, match="shape:NAME"):
        load_mesh("no_such_shape")


def test_importing_the_parser_is_light():
    """CLI registration imports it for help texts: it must not pull in numpy or trimesh."""
    code = "import sys, gshoi.data.object_spec; print(sorted({'numpy', 'trimesh'} & set(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, check=True
    )
    assert out.stdout.strip() == "[]"
