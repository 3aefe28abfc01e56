"""fit_pose round trips and bone-length calibration."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import random_euler

from gshoi import geometry as geo
from gshoi.errors import ShapeError
from gshoi.hand.fit import calibrate_shape, fit_pose, kabsch


def random_pose(hand, n, g):
    euler = random_euler(hand, n, g)
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    angle = torch.rand(n, 1, generator=g) * math.pi
    return hand.euler_to_pose(euler, axis * angle)


def test_kabsch_recovers_a_rigid_motion():
    g = torch.Generator().manual_seed(0)
    src = torch.randn(4, 6, 3, generator=g, dtype=torch.float64)
    R = geo.axis_angle_to_matrix(torch.randn(4, 3, generator=g, dtype=torch.float64))
    t = torch.randn(4, 3, generator=g, dtype=torch.float64)
    dst = src @ R.transpose(-1, -2) + t.unsqueeze(1)
    R2, t2 = kabsch(src, dst)
    torch.testing.assert_close(R2, R)
    torch.testing.assert_close(t2, t)


def test_round_trip_100_random_in_limit_poses(hand):
    g = torch.Generator().manual_seed(1)
    pose = random_pose(hand, 100, g)
    trans = torch.randn(100, 3, generator=g) * 0.2
    target = hand(pose, trans).keypoints
    res = fit_pose(hand, target.unsqueeze(1))
    err = res.keypoint_error.squeeze(1)
    assert float(err.mean()) < 1e-3  # mean keypoint error below 1 mm
    assert float(err.max()) < 5e-3
    refit = hand(res.pose[:, 0], res.trans[:, 0]).keypoints
    torch.testing.assert_close((refit - target).norm(dim=-1).mean(-1), err, atol=1e-6, rtol=0)
    lim = hand.limits
    assert (res.euler >= lim[..., 0] - 0.02).all() and (res.euler <= lim[..., 1] + 0.02).all()


def test_missing_and_low_confidence_keypoints(hand):
    g = torch.Generator().manual_seed(2)
    pose = random_pose(hand, 8, g)
    target = hand(pose).keypoints.clone()
    truth = target.clone()
    target[:, 8] = float("nan")  # index tip lost
    target[:, 12] += 0.05  # middle tip wildly wrong but confidence 0
    conf = torch.ones(8, 21)
    conf[:, 12] = 0.0
    res = fit_pose(hand, target.unsqueeze(1), confidence=conf.unsqueeze(1))
    kp = hand(res.pose[:, 0], res.trans[:, 0]).keypoints
    seen = [i for i in range(21) if i not in (8, 12)]
    assert float((kp[:, seen] - truth[:, seen]).norm(dim=-1).mean()) < 1e-3
    assert torch.isfinite(res.pose).all()


def test_smoothness_and_warm_start(hand):
    # A slow flexion sweep with jitter: the smooth fit jitters less than the independent one.
    F = 12
    g = torch.Generator().manual_seed(3)
    euler = torch.zeros(F, 15, 3)
    euler[:, :, 2] = torch.linspace(0.1, 0.8, F).unsqueeze(-1) * hand.limits[:, 2, 1] * 0.8
    pose = hand.euler_to_pose(euler, torch.zeros(F, 3))
    clean = hand(pose).keypoints
    noisy = clean + 0.004 * torch.randn(clean.shape, generator=g)
    free = fit_pose(hand, noisy)
    smooth = fit_pose(hand, noisy, smooth_weight=0.05)

    def jitter(kp):
        return (kp[2:] - 2 * kp[1:-1] + kp[:-2]).norm(dim=-1).mean()

    kp_free = hand(free.pose, free.trans).keypoints
    kp_smooth = hand(smooth.pose, smooth.trans).keypoints
    assert jitter(kp_smooth) < 0.7 * jitter(kp_free)
    # Warm-started from the answer, the solver stays there and stops early.
    warm = fit_pose(hand, clean, init_pose=pose, init_trans=torch.zeros(F, 3), iterations=5)
    assert float(warm.keypoint_error.max()) < 1e-4


def test_calibrate_shape_recovers_bone_lengths(hand):
    g = torch.Generator().manual_seed(4)
    true_shape = 0.08 * torch.randn(21, generator=g)
    pose = random_pose(hand, 6, g)
    kp = hand(pose, shape=true_shape).keypoints
    kp = kp + 0.0005 * torch.randn(kp.shape, generator=g)  # tracker noise
    kp[2, 5] = float("nan")
    shape = calibrate_shape(hand, kp)
    torch.testing.assert_close(hand.bone_lengths(shape), hand.bone_lengths(true_shape), atol=1e-3, rtol=0)
    # With the calibrated shape the fit is far better than with the default hand.
    default = fit_pose(hand, torch.nan_to_num(kp, 0.0)[:1])
    calibrated = fit_pose(hand, torch.nan_to_num(kp, 0.0)[:1], shape=shape)
    assert float(calibrated.keypoint_error.mean()) < 0.5 * float(default.keypoint_error.mean())


def test_bad_input_shapes(hand):
    with pytest.raises(ShapeError):
        fit_pose(hand, torch.zeros(3, 20, 3))
    with pytest.raises(ShapeError):
        calibrate_shape(hand, torch.full((3, 21, 3), float("nan")))
