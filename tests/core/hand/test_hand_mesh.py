"""The built-in hand's skin: watertight, hand-sized, well skinned, self-intersection free."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from gshoi.hand.poses import NAMED_POSES, named_pose
from gshoi.hand.regress import build_joint_regressor, regress_keypoints
from gshoi.hand.topology import FINGER_JOINTS, NUM_PARTS
from gshoi.mesh import buried_fraction, winding_number, winding_number_reference


def test_skin_is_a_watertight_hand_sized_mesh(hand):
    v = hand.rest_vertices().double().numpy()
    mesh = trimesh.Trimesh(v, hand.faces, process=False)
    assert 3000 <= len(v) <= 8000
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0  # outward-facing triangles
    assert mesh.euler_number == 2  # one closed surface of genus 0
    ext = mesh.bounding_box.extents
    # Hand length (wrist stub excluded) and breadth of an adult hand, roughly.
    length = v[:, 0].max() - 0.0
    assert 0.16 < length < 0.20
    assert 0.07 < ext[2] < 0.16
    # Adult hand volume is a few hundred millilitres (ours includes a short wrist stub).
    assert 250e-6 < mesh.volume < 600e-6


def test_weights_and_parts(hand):
    W = hand.skin_weights.double().numpy()
    assert (W >= 0).all()
    np.testing.assert_allclose(W.sum(1), 1.0, atol=1e-6)
    assert set(np.unique(hand.parts)) == set(range(NUM_PARTS))
    # Weights are smooth: across every mesh edge they change by a bounded amount.
    e = hand.faces[:, [0, 1]]
    assert np.abs(W[e[:, 0]] - W[e[:, 1]]).max() < 0.5


def test_shipped_asset_matches_a_fresh_build(hand):
    from gshoi.hand.build_asset import build_asset_arrays

    fresh = build_asset_arrays()
    assert fresh["vertices"].shape == hand.rest_vertices().shape
    np.testing.assert_allclose(fresh["vertices"], hand.rest_vertices().numpy(), atol=1e-6)
    np.testing.assert_array_equal(fresh["faces"], hand.faces)
    np.testing.assert_allclose(fresh["skin_weights"], hand.skin_weights.numpy(), atol=1e-5)
    np.testing.assert_allclose(fresh["regressor"], hand.regressor.numpy(), atol=1e-4)


def test_fast_winding_number_matches_the_reference():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.5, 1.5, size=(300, 3))
    ref = winding_number_reference(mesh.vertices, mesh.faces, pts)
    fast = winding_number(mesh.vertices, mesh.faces, pts)
    inside = np.linalg.norm(pts, axis=1) < 0.95
    outside = np.linalg.norm(pts, axis=1) > 1.05
    np.testing.assert_allclose(ref[inside], 1.0, atol=1e-6)
    np.testing.assert_allclose(ref[outside], 0.0, atol=1e-6)
    np.testing.assert_allclose(fast, ref, atol=0.02)


def test_buried_fraction_detects_an_overlap():
    a = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    b = a.copy()
    b.apply_translation([1.0, 0, 0])  # two overlapping balls in one (non-manifold) soup
    both = trimesh.util.concatenate([a, b])
    assert buried_fraction(a.vertices, a.faces)[0] == 0.0
    frac, _ = buried_fraction(both.vertices, both.faces)
    assert 0.2 < frac < 0.5  # the caps inside the other ball


def test_no_gross_self_intersection_bending_one_finger_at_a_time(hand):
    # Every finger (and the thumb) through random in-limit angles of all its joints.
    g = torch.Generator().manual_seed(0)
    lim = hand.limits
    for finger, joints in FINGER_JOINTS.items():
        for _ in range(3):
            euler = torch.zeros(15, 3)
            for k in joints:
                u = torch.rand(3, generator=g)
                euler[k - 1] = lim[k - 1, :, 0] + (lim[k - 1, :, 1] - lim[k - 1, :, 0]) * u
            pose = hand.euler_to_pose(euler, torch.zeros(3)).unsqueeze(0)
            v = hand(pose, with_vertices=True).vertices[0].numpy()
            frac, _ = buried_fraction(v, hand.faces)
            assert frac < 0.02, (finger, frac)


def test_no_gross_self_intersection_in_named_poses(hand):
    # Fist and point press the fingertips into the palm (contact); still no gross overlap.
    for name in NAMED_POSES:
        v = hand(named_pose(hand, name).unsqueeze(0), with_vertices=True).vertices[0].numpy()
        frac, _ = buried_fraction(v, hand.faces)
        assert frac < 0.05, (name, frac)


def test_regressed_joints_match_fk(hand):
    g = torch.Generator().manual_seed(7)
    lim = hand.limits
    euler = lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(100, 15, 3, generator=g)
    pose = hand.euler_to_pose(euler, torch.randn(100, 3, generator=g))
    out = hand(pose, torch.randn(100, 3, generator=g) * 0.1, with_vertices=True)
    kp = regress_keypoints(hand.regressor, out.vertices)
    err = (kp - out.keypoints).norm(dim=-1)
    assert float(err.mean()) < 3e-3
    # The regressor rows are convex combinations over the paper's supports.
    E = hand.regressor.double()
    assert (E >= 0).all()
    torch.testing.assert_close(E.sum(1), torch.ones(21, dtype=torch.float64), atol=1e-5, rtol=0)


def test_paper_rule_regressor_is_local(hand):
    # The paper's uniform rule: each keypoint is the mean of points of a single part.
    E = build_joint_regressor(hand.rest_vertices().numpy(), hand.parts, method="paper")
    for row in E:
        assert len(np.unique(hand.parts[row > 0])) == 1
    kp = E @ hand.rest_vertices().double().numpy()
    # Adjacency means sit within a finger radius of their joint.
    err = np.linalg.norm(kp - hand.rest_keypoints().double().numpy(), axis=1)
    assert np.median(err) < 0.012
