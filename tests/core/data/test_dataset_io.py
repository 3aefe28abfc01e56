"""Dataset directory reader/writer: round trip, splits by object, clear errors."""

import json

import numpy as np
import pytest
import torch

from gshoi.data.dataset import Dataset, DatasetWriter, check_name
from gshoi.data.shapes import make_shape
from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.gaussians.synthetic import synthetic_object_gaussians
from gshoi.hand import OpenHand


def _track(F=3, oid="box-0000"):
    hand = OpenHand()
    pose = torch.zeros(F, 16, 3)
    trans = torch.linspace(0, 0.01, F)[:, None].expand(F, 3).contiguous()
    return PoseTrack.from_pose(hand, pose, trans, object_id=oid)


def _write(tmp_path):
    mesh = make_shape("box")
    g = synthetic_object_gaussians(mesh, n_surface=200, n_interior=20, seed=0)
    w = DatasetWriter(tmp_path, preset="tiny", seed=3)
    w.add_object("box-0000", mesh, g, split="train", meta={"family": "box"})
    w.add_object("box-0001", mesh, None, split="test", meta={"family": "box"})
    w.add_sequence("box-0000-s0", "box-0000", _track(), _track(), kind="power")
    w.add_sequence("box-0001-s0", "box-0001", _track(oid="box-0001"))
    w.write_manifest()
    return mesh, g


def test_round_trip_and_splits(tmp_path):
    mesh, g = _write(tmp_path)
    ds = Dataset.open(tmp_path)
    assert ds.manifest["preset"] == "tiny" and ds.manifest["seed"] == 3
    assert ds.objects("train") == ["box-0000"] and ds.objects("test") == ["box-0001"]
    assert ds.sequences("test") == ["box-0001-s0"]
    assert ds.manifest["splits"]["train"] == ["box-0000-s0"]
    assert ds.object_of("box-0000-s0") == "box-0000"
    np.testing.assert_allclose(ds.object_mesh("box-0000").vertices, mesh.vertices, atol=1e-6)
    assert torch.allclose(ds.object_gaussians("box-0000").means, g.means, atol=1e-6)
    gt = ds.load_track("box-0000-s0", "gt")
    np.testing.assert_allclose(gt.keypoints, _track().keypoints, atol=1e-6)
    ds.save_track("box-0000-s0", "mine", gt)
    assert ds.has_track("box-0000-s0", "mine") and not ds.has_track("box-0001-s0", "noisy")
    with pytest.raises(GshoiError, match="overwrite"):
        ds.save_track("box-0000-s0", "gt", gt)
    with pytest.raises(MissingFileError):
        ds.load_track("box-0001-s0", "noisy")
    with pytest.raises(MissingFileError):
        ds.object_gaussians("box-0001")


def test_resumed_writer_keeps_entries(tmp_path):
    _write(tmp_path)
    w = DatasetWriter(tmp_path, note="second run")
    assert set(w.objects) == {"box-0000", "box-0001"} and len(w.sequences) == 2
    w.write_manifest()
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["preset"] == "tiny" and m["note"] == "second run" and len(m["sequences"]) == 2


def test_errors(tmp_path):
    with pytest.raises(MissingFileError, match="dataset make"):
        Dataset.open(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(FileFormatError, match="JSON"):
        Dataset.open(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(FileFormatError, match="format"):
        Dataset.open(tmp_path)
    for bad in ("../x", "a/b", "", ".."):
        with pytest.raises(GshoiError):
            check_name(bad)
    w = DatasetWriter(tmp_path / "d")
    with pytest.raises(GshoiError, match="split"):
        w.add_object("o", make_shape("box"), split="holdout")
    with pytest.raises(GshoiError, match="before"):
        w.add_sequence("s", "missing", _track())


@pytest.mark.parametrize("status", ["stopped", "building", "incomplete"])
def test_an_unfinished_build_opens_with_a_warning_that_says_how_to_finish(tmp_path, caplog, status):
    _write(tmp_path)
    m = json.loads((tmp_path / "manifest.json").read_text())
    (tmp_path / "manifest.json").write_text(json.dumps(m | {"status": status}))
    with caplog.at_level("WARNING", logger="gshoi.data.dataset"):
        ds = Dataset.open(tmp_path)
    assert len(ds.sequences()) == 2
    assert len(caplog.records) == 1 and status in caplog.text and "gshoi dataset make --out" in caplog.text


def test_a_complete_build_opens_silently(tmp_path, caplog):
    _write(tmp_path)
    m = json.loads((tmp_path / "manifest.json").read_text())
    for manifest in (m | {"status": "complete"}, {k: v for k, v in m.items() if k != "status"}):
        (tmp_path / "manifest.json").write_text(json.dumps(manifest))
        with caplog.at_level("WARNING", logger="gshoi.data.dataset"):
            Dataset.open(tmp_path)
    assert not caplog.records


def test_summary_counts_kinds_families_and_motion(tmp_path, capsys):
    """``gshoi dataset summary``: sequences per kind and per family (a family whose objects yielded
    nothing as 0), the median motion and the share that moved >= 5 cm, from the manifest."""
    from gshoi.cli.main import main

    mesh = make_shape("box")
    w = DatasetWriter(tmp_path, preset="tiny", seed=0)
    w.add_object("box-0000", mesh, None, split="train", meta={"family": "box"})
    w.add_object("can-0000", mesh, None, split="test", meta={"family": "can"})
    w.add_object("cup-0000", mesh, None, split="train", meta={"family": "cup"})
    for i, (kind, moved) in enumerate([("power", 120.0), ("pinch", 30.0), ("power", 80.0)]):
        w.add_sequence(f"box-0000-s{i}", "box-0000", _track(), kind=kind, object_moved_mm=moved)
    w.add_sequence("can-0000-s0", "can-0000", _track(oid="can-0000"), kind="hook", object_moved_mm=60.0)
    w.write_manifest()
    assert main(["dataset", "summary", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sequences"] == {"train": 3, "val": 0, "test": 1}
    assert out["sequences_per_kind"] == {"power": 2, "pinch": 1, "hook": 1}
    assert out["sequences_per_family"] == {"box": 3, "can": 1, "cup": 0}
    assert out["object_motion"] == {"sequences": 4, "median_mm": 70.0, "moved_5cm_fraction": 0.75}


def test_every_kth_sequence_in_id_order(tmp_path):
    _write(tmp_path)
    ds = Dataset.open(tmp_path)
    ids = ds.sequences()
    assert ds.sequences(every=1) == ids and ds.sequences(every=2) == ids[::2] and len(ids) == 2
    with pytest.raises(GshoiError, match="every"):
        ds.sequences(every=0)
