"""OpenHand forward kinematics: rigid bones, anatomy, mirroring, shape, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import random_euler

from gshoi import geometry as geo
from gshoi.errors import GshoiError, ShapeError
from gshoi.hand.anatomy import PUBLISHED_FINGER_LENGTH_MM
from gshoi.hand.base import HandModel
from gshoi.hand.openhand import OpenHand, finger_lengths_mm
from gshoi.hand.poses import NAMED_POSES, named_pose
from gshoi.hand.topology import FINGER_JOINTS, FINGER_KEYPOINTS, KEYPOINT_PARENTS

PAR = list(KEYPOINT_PARENTS[1:])


def random_pose(hand: OpenHand, n: int, seed: int, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    euler = random_euler(hand, n, g, dtype)
    go = torch.randn(n, 3, generator=g, dtype=dtype)
    return hand.euler_to_pose(euler, go)


def test_is_a_hand_model(hand):
    assert isinstance(hand, HandModel)
    assert hand.shape_dim == 21


def test_zero_pose_is_rest(hand):
    out = hand(torch.zeros(2, 16, 3), with_vertices=True)
    torch.testing.assert_close(out.keypoints[0], hand.rest_keypoints(), atol=1e-7, rtol=0)
    torch.testing.assert_close(out.vertices[1], hand.rest_vertices(), atol=1e-7, rtol=0)
    eye = torch.eye(4).expand(2, 16, 4, 4)
    torch.testing.assert_close(out.transforms, eye, atol=1e-6, rtol=0)


def test_bones_are_rigid_under_any_pose(hand):
    pose = random_pose(hand, 64, seed=1)
    trans = torch.randn(64, 3)
    kp = hand(pose, trans).keypoints
    lengths = (kp[:, 1:] - kp[:, PAR]).norm(dim=-1)
    rest = hand.bone_lengths()
    torch.testing.assert_close(lengths, rest.expand_as(lengths), atol=2e-6, rtol=0)
    torch.testing.assert_close(kp[:, 0], trans, atol=1e-6, rtol=0)  # trans is the wrist


def test_finger_totals_match_published_adults(hand):
    totals = finger_lengths_mm(hand)
    for finger, (male, female) in PUBLISHED_FINGER_LENGTH_MM.items():
        mean = 0.5 * (male + female)
        assert abs(totals[finger] - mean) / mean < 0.15, (finger, totals[finger], mean)


def test_positive_flexion_bends_towards_the_palm(hand):
    # Palm faces +y in the canonical frame: flexing any finger moves its tip to +y.
    for finger, joints in FINGER_JOINTS.items():
        euler = torch.zeros(15, 3)
        for k in joints:
            euler[k - 1, 2] = math.radians(40)
        kp = hand(hand.euler_to_pose(euler, torch.zeros(3)).unsqueeze(0)).keypoints[0]
        tip = FINGER_KEYPOINTS[finger][3]
        rest = hand.rest_keypoints()[tip]
        if finger == "thumb":  # the thumb bends across the palm, towards the little finger
            assert kp[tip, 2] < rest[2] - 0.01
        else:
            assert kp[tip, 1] > rest[1] + 0.03, finger


def test_flexion_is_about_the_bone_local_z_axis(hand):
    # Bending the index PIP by θ rotates the middle phalanx by θ about the PIP frame's z.
    euler = torch.zeros(15, 3)
    euler[1, 2] = 0.7
    out = hand(hand.euler_to_pose(euler, torch.zeros(3)).unsqueeze(0))
    kp = out.keypoints[0]
    z_axis = out.frames[0, 1, :3, 2]  # index MCP frame z (parent of the PIP)
    before = hand.rest_keypoints()[7] - hand.rest_keypoints()[6]
    after = kp[7] - kp[6]
    R = geo.axis_angle_to_matrix(0.7 * z_axis)
    torch.testing.assert_close(after, R @ before, atol=1e-6, rtol=0)


def test_global_orientation_rotates_about_the_wrist(hand):
    aa = torch.tensor([0.3, -1.2, 0.5])
    pose = torch.zeros(1, 16, 3)
    pose[0, 0] = aa
    kp = hand(pose, torch.tensor([[0.1, 0.2, 0.3]])).keypoints[0]
    expect = hand.rest_keypoints() @ geo.axis_angle_to_matrix(aa).T + torch.tensor([0.1, 0.2, 0.3])
    torch.testing.assert_close(kp, expect, atol=1e-6, rtol=0)


def test_left_hand_is_the_mirror_of_the_right():
    right, left = OpenHand("right"), OpenHand("left")
    pose_r = random_pose(right, 8, seed=2)
    euler = right.pose_to_euler(pose_r)
    euler_l = euler * torch.tensor([-1.0, -1.0, 1.0])  # twist, abduction flip; flexion stays
    M = torch.diag(torch.tensor([1.0, 1.0, -1.0]))
    go_l = pose_r[:, 0] * torch.tensor([-1.0, -1.0, 1.0])  # M R M for a reflection z → −z
    pose_l = left.euler_to_pose(euler_l, go_l)
    out_r = right(pose_r, with_vertices=True)
    out_l = left(pose_l, with_vertices=True)
    torch.testing.assert_close(out_l.keypoints, out_r.keypoints @ M, atol=1e-5, rtol=0)
    torch.testing.assert_close(out_l.vertices, out_r.vertices @ M, atol=1e-5, rtol=0)
    # Mirrored faces keep their outward orientation: the signed volume stays positive.
    v, f = out_l.vertices[0].double().numpy(), left.faces
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
    assert vol > 0


def test_shape_scales_bones(hand):
    shape = torch.zeros(21)
    shape[0] = math.log(1.1)  # global scale 1.1
    shape[6] = math.log(1.2)  # index proximal (bone 6 ends at keypoint 6) 1.2 more
    lengths = hand.bone_lengths(shape)
    base = hand.bone_lengths()
    expect = base * 1.1
    expect[5] *= 1.2
    torch.testing.assert_close(lengths, expect, atol=1e-7, rtol=1e-6)
    # The skin follows: index-tip vertices move out by the extra proximal length.
    out = hand(torch.zeros(1, 16, 3), shape=shape, with_vertices=True)
    kp = out.keypoints[0]
    torch.testing.assert_close(kp, hand.rest_keypoints(shape), atol=1e-6, rtol=0)
    tip_v = hand.rest_vertices()[:, 0].argmax()  # farthest vertex along +x: a fingertip
    moved = out.vertices[0, tip_v] - hand.rest_vertices()[tip_v]
    assert moved.norm() > 0.005


def test_euler_round_trip(hand):
    pose = random_pose(hand, 32, seed=3, dtype=torch.float64)
    hand64 = OpenHand(dtype=torch.float64)
    euler = hand64.pose_to_euler(pose)
    back = hand64.euler_to_pose(euler, pose[:, 0])
    R1, R2 = geo.axis_angle_to_matrix(pose), geo.axis_angle_to_matrix(back)
    torch.testing.assert_close(R1, R2, atol=1e-10, rtol=0)
    lim = hand64.limits
    assert ((euler >= lim[..., 0] - 1e-9) & (euler <= lim[..., 1] + 1e-9)).all()


def test_gradients_are_finite_at_the_zero_pose(hand):
    pose = torch.zeros(2, 16, 3, requires_grad=True)
    shape = torch.zeros(2, 21, requires_grad=True)
    out = hand(pose, shape=shape, with_vertices=True)
    (out.keypoints.sum() + out.vertices.sum()).backward()
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0
    assert torch.isfinite(shape.grad).all() and shape.grad.abs().sum() > 0


def test_batch_and_dtype_consistency(hand):
    pose = random_pose(hand, 5, seed=4)
    batched = hand(pose).keypoints
    single = torch.cat([hand(p.unsqueeze(0)).keypoints for p in pose])
    torch.testing.assert_close(batched, single)
    out64 = hand(pose.double()).keypoints
    assert out64.dtype == torch.float64
    torch.testing.assert_close(out64.float(), batched, atol=1e-5, rtol=0)


def test_skin_weights_follow_their_bones(hand):
    # A vertex fully bound to one joint moves exactly with that joint's frame.
    pose = random_pose(hand, 3, seed=5)
    out = hand(pose, with_vertices=True)
    W = hand.skin_weights
    rigid = (W.max(1).values > 1 - 1e-6).nonzero().squeeze(1)
    assert len(rigid) > 1000
    j = W[rigid].argmax(1)
    v0 = hand.rest_vertices()[rigid]
    T = out.transforms[:, j]  # [B, n, 4, 4]
    expect = (T[..., :3, :3] @ v0.unsqueeze(-1)).squeeze(-1) + T[..., :3, 3]
    torch.testing.assert_close(out.vertices[:, rigid], expect, atol=1e-6, rtol=0)


def test_named_poses_and_errors(hand):
    for name in NAMED_POSES:
        assert named_pose(hand, name).shape == (16, 3)
    with pytest.raises(GshoiError, match="unknown pose"):
        named_pose(hand, "jazz-hands")
    with pytest.raises(ShapeError, match=r"\[B, 16, 3\]"):
        hand(torch.zeros(2, 15, 3))
    with pytest.raises(ShapeError, match="shape"):
        hand(torch.zeros(2, 16, 3), shape=torch.zeros(2, 10))
    with pytest.raises(GshoiError, match="side"):
        OpenHand("middle")
