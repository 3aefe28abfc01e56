"""Pose-track files: round trip, validation, sub-tracks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, MissingFileError
from gshoi.hand import OpenHand, named_pose


@pytest.fixture(scope="module")
def track() -> PoseTrack:
    hand = OpenHand()
    pose = torch.stack([named_pose(hand, n) for n in ("open", "grasp", "fist")])
    trans = torch.tensor([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0]])
    return PoseTrack.from_pose(hand, pose, trans, object_id="mug-0", fps=30.0)


def test_round_trip(track, tmp_path):
    track.extras["tracker_keypoints"] = track.keypoints + 0.001
    back = PoseTrack.load(track.save(tmp_path / "t.npz"))
    for k in ("global_orient", "finger_pose", "trans", "shape", "keypoints"):
        np.testing.assert_array_equal(getattr(back, k), getattr(track, k))
    assert (back.hand_model, back.object_id, back.fps, back.side) == (
        "openhand",
        "mug-0",
        30.0,
        "right",
    )
    np.testing.assert_array_equal(back.extras["tracker_keypoints"], track.extras["tracker_keypoints"])
    hand = OpenHand()
    kp = hand(back.pose, torch.from_numpy(back.trans)).keypoints.numpy()
    np.testing.assert_allclose(kp, track.keypoints, atol=1e-6)
    assert len(back.frames("last")) == 1 and len(back.frames(1)) == 1 and len(back.frames("all")) == 3
    np.testing.assert_array_equal(back.frames(-1).trans, back.trans[-1:])


def test_bad_files(track, tmp_path):
    with pytest.raises(MissingFileError):
        PoseTrack.load(tmp_path / "nope.npz")
    (tmp_path / "garbage.npz").write_bytes(b"\x00garbage")
    with pytest.raises(FileFormatError, match=r"garbage\.npz"):
        PoseTrack.load(tmp_path / "garbage.npz")
    np.savez(tmp_path / "partial.npz", trans=track.trans)
    with pytest.raises(FileFormatError, match="lacks"):
        PoseTrack.load(tmp_path / "partial.npz")
    bad = {k: getattr(track, k) for k in ("global_orient", "finger_pose", "trans", "shape", "keypoints")}
    bad["trans"] = bad["trans"].copy()
    bad["trans"][1, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **bad)
    with pytest.raises(FileFormatError, match="NaN"):
        PoseTrack.load(tmp_path / "nan.npz")
    bad["trans"] = np.zeros((2, 3))
    np.savez(tmp_path / "short.npz", **bad)
    with pytest.raises(FileFormatError, match="trans"):
        PoseTrack.load(tmp_path / "short.npz")
