"""Pose-track format version 2: object motion and phases; version-1 files load as static."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gshoi.data.track import FORMAT_VERSION, PHASES, PoseTrack
from gshoi.errors import FileFormatError
from gshoi.hand import OpenHand, named_pose

HAND_KEYS = ("global_orient", "finger_pose", "trans", "shape", "keypoints")


@pytest.fixture(scope="module")
def moving() -> PoseTrack:
    """Four frames; the object turns about z and slides along x; phases approach..move."""
    hand = OpenHand()
    pose = torch.stack([named_pose(hand, n) for n in ("open", "grasp", "fist", "fist")])
    trans = torch.tensor([[0.0, 0.0, 0.1], [0.01, 0.0, 0.08], [0.02, 0.0, 0.06], [0.02, 0.0, 0.06]])
    rot = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [0.0, 0.0, np.pi / 2], [0.1, -0.2, 0.5]])
    obj_t = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.05, 0.0], [0.3, 0.0, -0.1]])
    return PoseTrack.from_pose(
        hand, pose, trans, object_rot=rot, object_trans=obj_t, phase=np.array([0, 1, 2, 3]), object_id="mug-0"
    )


def test_v2_round_trip_exact(moving, tmp_path):
    path = moving.save(tmp_path / "m.npz")
    with np.load(path) as z:
        assert int(z["format_version"]) == FORMAT_VERSION == 2
        assert z["phase"].dtype == np.int8
    back = PoseTrack.load(path)
    for k in (*HAND_KEYS, "object_rot", "object_trans", "phase"):
        np.testing.assert_array_equal(getattr(back, k), getattr(moving, k))
    assert back.object_rot.dtype == back.object_trans.dtype == np.float32
    assert not back.static
    sub = back.frames(slice(1, 3))
    np.testing.assert_array_equal(sub.object_trans, moving.object_trans[1:3])
    np.testing.assert_array_equal(sub.phase, [1, 2])
    assert back.frames("last").phase.tolist() == [3] and len(back.frames(-1).object_rot) == 1


def test_v1_file_loads_static(moving, tmp_path):
    """A file in the version-1 layout (written with numpy directly, as gshoi 1 did)."""
    np.savez(
        tmp_path / "v1.npz",
        format_version=np.array(1),
        hand_model=np.array("openhand"),
        object_id=np.array("mug-0"),
        fps=np.array(30.0),
        side=np.array("right"),
        **{k: getattr(moving, k) for k in HAND_KEYS},
    )
    t = PoseTrack.load(tmp_path / "v1.npz")
    assert t.static and t.phase is None
    assert (
        t.object_rot.shape == t.object_trans.shape == (4, 3)
        and not t.object_rot.any()
        and not t.object_trans.any()
    )
    np.testing.assert_array_equal(t.world_keypoints(), moving.keypoints)  # world frame = object frame
    # Saving it again writes version 2, which reads back the same static track.
    again = PoseTrack.load(t.save(tmp_path / "v2.npz"))
    assert again.static and again.phase is None
    np.testing.assert_array_equal(again.keypoints, t.keypoints)


def test_static_means_constant_pose(moving):
    rest = PoseTrack(**{k: getattr(moving, k) for k in HAND_KEYS})
    assert rest.static and rest.phase is None
    fixed = PoseTrack(
        **{k: getattr(moving, k) for k in HAND_KEYS}, object_trans=np.tile([0.0, 0.0, 0.5], (4, 1))
    )
    assert fixed.static  # placed away from the origin, but never moving


def test_world_keypoints_by_hand(moving):
    """Frame 2: 90 degrees about z maps (x, y, z) -> (-y, x, z), then the translation."""
    kp = moving.keypoints[2].astype(np.float64)
    expect = np.stack([-kp[:, 1], kp[:, 0], kp[:, 2]], 1) + [0.2, 0.05, 0.0]
    world = moving.world_keypoints()
    assert world.shape == (4, 21, 3) and world.dtype == np.float32
    np.testing.assert_allclose(world[2], expect, atol=1e-6)
    np.testing.assert_allclose(world[0], moving.keypoints[0], atol=1e-7)  # identity frame
    # Rigid: distances between keypoints are those of the object frame on every frame.
    d = lambda p: np.linalg.norm(p[:, None] - p[None], axis=-1)  # noqa: E731
    for f in range(4):
        np.testing.assert_allclose(d(world[f]), d(moving.keypoints[f]), atol=2e-6)


def _v2_file(moving, path, **override):
    arrays = {k: getattr(moving, k) for k in (*HAND_KEYS, "object_rot", "object_trans")}
    arrays.update(format_version=np.array(2), phase=moving.phase)
    arrays.update(override)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ({"object_rot": np.zeros((3, 3))}, r"'object_rot' must be \[4, 3\].*got \(3, 3\)"),
        ({"object_trans": np.zeros((4, 2))}, r"'object_trans' must be \[4, 3\]"),
        ({"object_trans": np.where(np.eye(4, 3, dtype=bool), np.nan, 0.0)}, r"'object_trans' contains NaN"),
        ({"object_rot": np.full((4, 3), 1e7)}, r"'object_rot' holds values beyond"),
        ({"object_rot": np.full((4, 3), "a")}, r"'object_rot' must hold numbers"),
        ({"phase": np.array([0, 1, 5, 2], np.int8)}, r"'phase' holds code 5 at frame 2; codes are -1"),
        ({"phase": np.array([0, -2, 1, 2])}, r"'phase' holds code -2 at frame 1"),
        ({"phase": np.array([0, 1, 2])}, r"'phase' must be \[4\]"),
        ({"phase": np.array([0.0, 1.0, 2.0, 3.5])}, r"'phase' must hold integer phase codes"),
        ({"format_version": np.array(1)}, r"format_version 1 but holds the version-2 field"),
        ({"format_version": np.array(3)}, r"newer than this gshoi"),
    ],
)
def test_bad_v2_fields_refused(moving, tmp_path, override, message):
    path = _v2_file(moving, tmp_path / "bad.npz", **override)
    with pytest.raises(FileFormatError, match=message) as exc:
        PoseTrack.load(path)
    assert "bad.npz" in str(exc.value)


def test_constructor_validates(moving):
    base = {k: getattr(moving, k) for k in HAND_KEYS}
    with pytest.raises(FileFormatError, match=r"'phase' holds code 9"):
        PoseTrack(**base, phase=[0, 9, 0, 0])
    with pytest.raises(FileFormatError, match=r"'object_rot' contains NaN or Inf \(frame 3\)"):
        PoseTrack(**base, object_rot=np.array([[0, 0, 0]] * 3 + [[np.inf, 0, 0]]))
    t = PoseTrack(**base, phase=np.array([-1, 0, 4, 2.0]))  # whole floats are accepted in memory
    assert t.phase.dtype == np.int8 and t.phase.tolist() == [-1, 0, 4, 2] and PHASES[4] == "release"
