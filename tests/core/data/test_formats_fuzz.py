"""External MANO sequences (load_mano_sequence) from elsewhere: fuzzed .npz/.npy/.pkl/.json files
become valid tracks or are refused naming the file and the field."""

from __future__ import annotations

import json

import numpy as np
import pytest
from synthetic_mano import make_model

from gshoi.data.formats import load_mano_sequence
from gshoi.errors import FileFormatError
from gshoi.hand.mano import ManoHand
from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import check_track, mano_sequence_target

pytestmark = pytest.mark.usefixtures("one_torch_thread")
F = 8


@pytest.fixture(scope="module")
def hand():
    return ManoHand(make_model(0), side="right")


@pytest.fixture(scope="module")
def seq():
    rng = np.random.default_rng(1)
    return {"hand_pose": rng.normal(0, 0.2, (F, 45)), "global_orient": rng.normal(0, 0.3, (F, 3)),
            "transl": rng.normal(0, 0.05, (F, 3)), "betas": np.zeros(10)}  # fmt: skip


def test_fuzzed_sequences_load_or_are_refused_by_name(hand):
    fuzz.assert_clean(mano_sequence_target(hand), 150, seed=0)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"hand_pose": np.zeros((0, 45))}, r"'hand_pose' must be \[F, 45\]"),
        ({"fps": np.array([30.0, 60.0])}, r"'fps' must be a single number"),
        ({"fps": np.array(np.nan)}, r"'fps' contains NaN|'fps' = nan must be a frame rate"),
        ({"flat_hand_mean": np.array("no")}, r"'flat_hand_mean' must be a single true/false"),
        ({"transl": np.full((F, 3), 1e30)}, r"'transl' holds values beyond"),
        ({"betas": np.zeros((2, 3, 10))}, r"'betas' must be \[10\] or \[8, 10\]"),
        (
            {"global_orient": np.zeros((F + 1, 3)), "hand_pose": np.zeros((F, 48))},
            r"'global_orient' must be \[8, 3\]",
        ),
        (
            {"hand_pose": np.zeros((F, 7)), "global_orient": None},
            r"'hand_pose' has 7 values a frame and there is no",
        ),
    ],
)
def test_bad_fields_are_refused_naming_them(tmp_path, hand, seq, edit, match):
    data = {k: v for k, v in {**seq, **edit}.items() if v is not None}
    path = tmp_path / "s.npz"
    path.write_bytes(fuzz.npz_bytes(data))
    with pytest.raises(FileFormatError, match=rf"s\.npz: {match}"):
        load_mano_sequence(path, hand)


def test_the_frames_cap_applies_to_sequences(tmp_path, hand, seq, monkeypatch):
    path = tmp_path / "long.json"
    path.write_text(json.dumps({k: v.tolist() for k, v in seq.items()}))
    monkeypatch.setenv("GSHOI_MAX_TRACK_FRAMES", "5")
    with pytest.raises(
        FileFormatError, match=r"long\.json: 'hand_pose' has 8 frames, more than the limit of 5"
    ):
        load_mano_sequence(path, hand)
    monkeypatch.delenv("GSHOI_MAX_TRACK_FRAMES")
    check_track(load_mano_sequence(path, hand))


def test_object_members_go_through_the_restricted_unpickler(tmp_path, hand, seq):
    obj = np.empty((), dtype=object)
    obj[()] = {"params": {"fullpose": seq["hand_pose"], "global_orient": seq["global_orient"],
                          "transl": seq["transl"]}}  # fmt: skip
    path = tmp_path / "grab.npz"
    path.write_bytes(fuzz.npz_bytes({"rhand": obj}))
    check_track(load_mano_sequence(path, hand))
    evil = fuzz.lying_header((1,), "|O", b"cos\nsystem\n(S'true'\ntR.")
    path.write_bytes(fuzz.npz_bytes({"rhand": evil}))
    with pytest.raises(
        FileFormatError, match=r"refused to load os\.system from .*grab\.npz: MANO sequence field 'rhand'"
    ):
        load_mano_sequence(path, hand)


def test_a_lying_npy_header_is_refused_before_allocating(tmp_path, hand):
    path = tmp_path / "s.npy"
    path.write_bytes(fuzz.lying_header((10**7, 48), "<f8"))
    with pytest.raises(
        FileFormatError, match=r"s\.npy: MANO sequence: the header declares shape \(10000000, 48\)"
    ):
        load_mano_sequence(path, hand)
