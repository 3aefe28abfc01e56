"""The pose fit's hand shape (DenoiseConfig.fit_shape): the track's, or measured from the joints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gshoi.data.track import PoseTrack
from gshoi.denoiser import DenoiseConfig, Denoiser
from gshoi.errors import GshoiError
from gshoi.hand import OpenHand, named_pose

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tracks():
    """A 10-frame grasp (the truth) and the same poses reported with 6 % longer / shorter bones."""
    hand = OpenHand()
    F = 10
    pose = named_pose(hand, "grasp").expand(F, 16, 3).clone()
    pose[:, 1:] *= torch.linspace(0.8, 1.0, F)[:, None, None]  # the fingers close over time
    trans = torch.zeros(F, 3)
    trans[:, 2] = torch.linspace(0.0, 0.01, F)
    shape = torch.zeros(21)
    truth = PoseTrack.from_pose(hand, pose, trans, shape, object_id="box")
    off = shape.clone()
    off[1:] = torch.from_numpy(np.random.default_rng(0).choice([-0.06, 0.06], 20)).float()
    reported = PoseTrack.from_pose(hand, pose, trans, off, object_id="box")
    return truth, reported


def test_joints_shape_recovers_the_bone_lengths_the_track_got_wrong():
    truth, reported = _tracks()
    joints = torch.as_tensor(truth.keypoints)  # a perfect denoiser's output
    err = {}
    for mode in ("track", "joints"):
        den = Denoiser("shipped:anchor", config=DenoiseConfig(fit_shape=mode))
        fitted = den.fit(joints, reported)
        err[mode] = float(np.linalg.norm(fitted.keypoints - truth.keypoints, axis=-1).mean() * 1e3)
        if mode == "joints":
            np.testing.assert_allclose(fitted.shape[1:], truth.shape[1:], atol=0.01)
    assert err["joints"] < 0.5 < 2.0 < err["track"], err


def test_fit_shape_is_validated():
    with pytest.raises(GshoiError, match="fit_shape"):
        DenoiseConfig(fit_shape="mano")
