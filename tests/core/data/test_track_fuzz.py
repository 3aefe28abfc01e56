"""Pose tracks and tracker recordings from elsewhere (PoseTrack.load): fuzzed and mutated files load
as valid tracks or are refused naming the file and field; .npz resource caps (docs/formats.md)."""

from __future__ import annotations

import io
import pickle
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gshoi.data.track import MAX_ABS, PoseTrack
from gshoi.errors import FileFormatError
from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import (
    DEMO,
    check_track,
    pose_track_target,
    recording_samples,
    recording_target,
)

KEYS = ("global_orient", "finger_pose", "trans", "keypoints", "shape")


@pytest.fixture(scope="module")
def demo() -> dict[str, np.ndarray]:
    with np.load(DEMO / "gt.npz") as z:
        return {k: z[k] for k in z.files}


def _save(path: Path, arrays: dict, **kw) -> Path:
    path.write_bytes(fuzz.npz_bytes(arrays, **kw))
    return path


def test_fuzzed_tracks_load_or_are_refused_by_name():
    fuzz.assert_clean(pose_track_target(), 150, seed=0)


def test_fuzzed_tracker_recordings_load_or_are_refused_by_name():
    fuzz.assert_clean(recording_target(), 120, seed=0)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("finger_pose", np.full((40, 15, 3), "abc")),  # the strings
        ("shape", np.array(["a", "b"])),
        ("format_version", np.array([1, 2])),  # an array where a number belongs
        ("format_version", np.array("1")),
        ("fps", np.array(np.nan)),
        ("fps", np.array(1e30)),
        ("trans", np.full((40, 3), 1e30)),
        ("side", np.array(["right", "left"])),
        ("hand_model", np.array(3)),
    ],
)
def test_wrong_types_and_values_are_refused_naming_the_field(tmp_path, demo, key, value):
    path = _save(tmp_path / "t.npz", {**demo, key: value})
    with pytest.raises(FileFormatError, match=rf"t\.npz: .*{key}"):
        PoseTrack.load(path)


@pytest.mark.parametrize("key", ["finger_pose", "object_id"])
def test_object_arrays_are_refused_without_advising_unpickling(tmp_path, demo, key):
    obj = np.empty((), dtype=object)
    obj[()] = {"x": 1}
    path = _save(tmp_path / "o.npz", {**demo, key: obj})
    with pytest.raises(
        FileFormatError, match=rf"o\.npz: pose track field '{key}': holds Python objects"
    ) as e:
        PoseTrack.load(path)
    for phrase in fuzz.BANNED_PHRASES:
        assert phrase not in str(e.value).lower()


def test_a_header_that_lies_about_its_size_is_refused_before_allocating(tmp_path, demo):
    lie = fuzz.lying_header((10**9, 21, 3))
    path = _save(tmp_path / "l.npz", {**demo, "keypoints": lie})
    tracemalloc.start()
    try:
        with pytest.raises(
            FileFormatError, match=r"l\.npz: pose track field 'keypoints': the header declares"
        ):
            PoseTrack.load(path)
        assert tracemalloc.get_traced_memory()[1] < 8 << 20
    finally:
        tracemalloc.stop()


def test_zip_bombs_are_refused_before_inflating(tmp_path, demo, monkeypatch):
    buf = io.BytesIO(fuzz.bomb_archive(80, "keypoints.npy"))
    with zipfile.ZipFile(buf, "a") as z:
        for k, v in demo.items():
            if k != "keypoints":
                z.writestr(k + ".npy", fuzz.npy_bytes(v))
    path = tmp_path / "bomb.npz"
    path.write_bytes(buf.getvalue())
    tracemalloc.start()
    try:
        with pytest.raises(
            FileFormatError, match=r"bomb\.npz: pose track member 'keypoints.npy' inflates to"
        ):
            PoseTrack.load(path)
        assert tracemalloc.get_traced_memory()[1] < 8 << 20
    finally:
        tracemalloc.stop()
    monkeypatch.setenv("GSHOI_NPZ_MAX_RATIO", "100000")  # a genuine, very compressible file: allowed
    with pytest.raises(FileFormatError, match=r"field 'keypoints' must be \[40, 21, 3\]"):
        PoseTrack.load(path)


def test_compressed_tracks_within_the_ratio_load(tmp_path, demo):
    back = PoseTrack.load(_save(tmp_path / "z.npz", demo, compress=True))
    np.testing.assert_array_equal(back.keypoints, demo["keypoints"])


def test_the_frames_cap_keyword_and_environment_variable(tmp_path, demo, monkeypatch):
    path = _save(tmp_path / "f.npz", demo)
    with pytest.raises(FileFormatError, match=r"f\.npz: .*'global_orient' has 40 frames.*max_track_frames"):
        PoseTrack.load(path, max_frames=39)
    monkeypatch.setenv("GSHOI_MAX_TRACK_FRAMES", "10")
    with pytest.raises(FileFormatError, match="GSHOI_MAX_TRACK_FRAMES"):
        PoseTrack.load(path)
    assert len(PoseTrack.load(path, max_frames=40)) == 40


def test_recordings_keep_their_extras_and_sub_tracks_work(tmp_path):
    s = recording_samples()[0]
    path = tmp_path / "probe.npz"
    path.write_bytes(s.files["probe.npz"])
    t = PoseTrack.load(path)
    assert str(t.extras["pose_source"]) == "palm_rigid" and np.isnan(t.extras["tracker_keypoints"][3]).all()
    last = t.frames("last")  # a 0-d text extra used to break frame slicing
    assert (
        last.extras["tracker_keypoints"].shape == (1, 21, 3)
        and str(last.extras["pose_source"]) == "palm_rigid"
    )


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("extra_confidence", lambda F: np.full((F, 21), 2.0, np.float32), "must lie in"),
        ("extra_timestamps", lambda F: np.full(F, np.nan), "NaN"),
        ("extra_tracker_keypoints", lambda F: np.zeros((F, 20, 3)), r"must be \["),
        ("extra_pose_source", lambda F: np.zeros(3), "must be text"),
    ],
)
def test_bad_recording_extras_are_refused_by_name(tmp_path, demo, key, value, match):
    path = _save(tmp_path / "r.npz", {**demo, key: value(len(demo["trans"]))})
    with pytest.raises(
        FileFormatError, match=rf"r\.npz: .*'{key}'.*{match}|r\.npz: field '{key}' contains {match}"
    ):
        PoseTrack.load(path)


def test_a_pickle_disguised_as_a_track_is_refused(tmp_path):
    path = tmp_path / "p.npz"
    path.write_bytes(pickle.dumps({"global_orient": np.zeros((1, 3))}))
    with pytest.raises(FileFormatError, match=r"p\.npz: not a readable pose track \.npz") as e:
        PoseTrack.load(path)
    assert "allow_pickle" not in str(e.value)


_values = st.floats(-10, 10, allow_nan=False, width=32)


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(F=st.integers(1, 5), S=st.integers(0, 21), fps=st.floats(0.5, 1000), data=st.data())
def test_valid_tracks_round_trip(tmp_path_factory, F, S, fps, data):
    def arr(*shape):
        n = int(np.prod(shape))
        return np.array(data.draw(st.lists(_values, min_size=n, max_size=n)), np.float32).reshape(shape)

    t = PoseTrack(
        arr(F, 3), arr(F, 15, 3), arr(F, 3), arr(S), arr(F, 21, 3), object_id="o-1", fps=fps, side="left"
    )
    back = PoseTrack.load(t.save(tmp_path_factory.mktemp("rt") / "t.npz"))
    check_track(back)
    for k in KEYS:
        np.testing.assert_array_equal(getattr(back, k), getattr(t, k))
    assert (back.fps, back.side, back.object_id) == (fps, "left", "o-1")
    assert MAX_ABS >= 10
