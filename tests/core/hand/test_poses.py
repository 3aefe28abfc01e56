"""Named poses: in the limits, contact poses touch skin to skin, no self-intersection; the limits."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh

from gshoi.errors import GshoiError
from gshoi.hand import OpenHand
from gshoi.hand.poses import (
    NAMED_POSES,
    POSE_CONTACTS,
    close_contacts,
    interfinger_depth,
    named_euler,
    named_pose,
    part_gap,
)
from gshoi.hand.topology import PART_NAMES

#: Skin contact: gap at most 1.5 mm, interpenetration at most 1 mm (the brief of issue 14).
MAX_GAP, MAX_DEPTH = 1.5e-3, 1.0e-3
#: Overlap allowed between other segments of different fingers (fist: the curled index presses
#: on the folded thumb's proximal phalanx by ~1.5 mm on the 3 mm skin mesh).
MAX_INTERFINGER = 2.0e-3


def _skin(hand, euler, shape=None):
    pose = hand.euler_to_pose(euler, torch.zeros(3)).unsqueeze(0)
    return hand(pose, shape=None if shape is None else shape[None], with_vertices=True).vertices[0].numpy()


def test_part_gap_of_two_balls_matches_the_analytic_gap():
    # Two balls (radius 8 mm) labelled as the thumb and index distal parts.
    r = 0.008
    ball = trimesh.creation.icosphere(subdivisions=3, radius=r)
    for centre_dist, expected in ((0.020, 0.004), (0.016, 0.0), (0.014, -0.002)):
        b = ball.copy()
        b.apply_translation([centre_dist, 0, 0])
        both = trimesh.util.concatenate([ball, b])
        ids = [PART_NAMES.index("thumb_distal"), PART_NAMES.index("index_distal")]
        parts = np.repeat(ids, len(ball.vertices))
        fake = SimpleNamespace(faces=np.asarray(both.faces), parts=parts)
        gap = part_gap(fake, both.vertices, "thumb_distal", "index_distal")
        # Facets of the level-3 icosphere sit up to 0.1 mm inside the sphere.
        assert abs(gap - expected) < 2.5e-4, (centre_dist, gap)
    with pytest.raises(GshoiError, match="unknown hand part"):
        part_gap(fake, both.vertices, "thumb_distal", "wrist")


def test_every_named_pose_is_within_the_limits(hand):
    lim = hand.limits
    for name in NAMED_POSES:
        e = named_euler(name)
        assert (e >= lim[..., 0] - 1e-6).all() and (e <= lim[..., 1] + 1e-6).all(), name
    left = OpenHand(side="left")
    for name in NAMED_POSES:
        e = left.pose_to_euler(named_pose(left, name))
        assert (e >= left.limits[..., 0] - 1e-4).all() and (e <= left.limits[..., 1] + 1e-4).all(), name


@pytest.mark.slow
def test_contact_poses_touch_skin_to_skin_without_other_overlap(hand):
    for name, contacts in POSE_CONTACTS.items():
        v = _skin(hand, named_euler(name))
        for a, b in contacts:
            gap = part_gap(hand, v, a, b)
            assert -MAX_DEPTH <= gap <= MAX_GAP, (name, a, b, gap)
        depth, pair = interfinger_depth(hand, v, skip=contacts)
        assert depth <= MAX_INTERFINGER, (name, pair, depth)


def test_left_hand_pinch_touches_like_the_right():
    # The left hand is the mirror image and named_pose mirrors the angles: same skin gap.
    right, left = OpenHand(), OpenHand(side="left")
    gaps = []
    for h in (right, left):
        v = h(named_pose(h, "pinch").unsqueeze(0), with_vertices=True).vertices[0].numpy()
        gaps.append(part_gap(h, v, "thumb_distal", "index_distal"))
    assert -MAX_DEPTH <= gaps[0] <= MAX_GAP
    assert abs(gaps[0] - gaps[1]) < 1e-5


@pytest.mark.slow
def test_other_named_poses_have_no_interfinger_overlap(hand):
    for name in NAMED_POSES:
        if name in POSE_CONTACTS:
            continue
        depth, pair = interfinger_depth(hand, _skin(hand, named_euler(name)))
        assert depth <= MAX_INTERFINGER, (name, pair, depth)


@pytest.mark.slow
def test_contact_poses_close_on_other_hand_shapes(hand):
    # As named, the default-hand angles miss (or overshoot) by up to ~4 mm on these shapes
    # (bench/hand_poses.py); close_contacts brings every contact back into the tolerance.
    g = torch.Generator().manual_seed(3)
    lim = hand.limits
    for _ in range(2):
        shape = 0.05 * torch.randn(hand.shape_dim, generator=g)
        for name, contacts in POSE_CONTACTS.items():
            e = close_contacts(hand, name, shape)
            assert (e >= lim[..., 0] - 1e-6).all() and (e <= lim[..., 1] + 1e-6).all(), name
            v = _skin(hand, e, shape)
            for a, b in contacts:
                gap = part_gap(hand, v, a, b)
                assert -MAX_DEPTH <= gap <= MAX_GAP, (name, a, b, gap)
            depth, pair = interfinger_depth(hand, v, skip=contacts)
            assert depth <= MAX_INTERFINGER, (name, pair, depth)
    with pytest.raises(GshoiError, match="no skin contacts"):
        close_contacts(hand, "fist")


def _metacarpal_angles(hand, cmc: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Radial and palmar abduction (deg) of the thumb metacarpal from the index metacarpal.

    cmc: [N, 3] CMC Euler angles (rad). Radial: angle in the palm plane (x-z, palm facing +y)
    from the index metacarpal towards the thumb side; palmar: elevation out of the palm plane.
    """
    e = torch.zeros(len(cmc), 15, 3)
    e[:, 12] = cmc
    out = hand(hand.euler_to_pose(e, torch.zeros(len(cmc), 3)))
    d = out.frames[:, 13, :3, 0].double().numpy()
    kp = hand.rest_keypoints().double().numpy()
    ref = kp[5] - kp[0]  # the index metacarpal
    ang_ref = math.atan2(ref[2], ref[0])
    radial = np.degrees(np.arctan2(d[:, 2], d[:, 0]) - ang_ref)
    palmar = np.degrees(np.arcsin(d[:, 1]))
    return radial, palmar


def test_thumb_cmc_limits_reach_the_published_ranges(hand):
    # Clinical goniometry from the thumb alongside the index: radial abduction to 60 deg
    # (e-hand.com reference values; 63 (53-71) Barakat et al. 2013) and palmar abduction
    # (anteposition) to 61 (Barakat; 70 AAOS, 45 e-hand.com): the in-limit CMC angles reach both;
    # the old box (abduction -25..35, flexion -25..50) reached 58 and 59 deg.
    lo, hi = hand.limits[12, :, 0], hand.limits[12, :, 1]
    g = torch.Generator().manual_seed(0)
    cmc = lo + (hi - lo) * torch.rand(4000, 3, generator=g)
    radial, palmar = _metacarpal_angles(hand, cmc)
    assert radial.max() >= 60.0
    assert palmar.max() >= 61.0
    # ...and not far past the largest published values (palmar 70, radial 71 at most).
    assert palmar.max() <= 75.0 and radial.max() <= 80.0
    # The thumb rests at 23 deg radial, 9 deg palmar abduction (the mapping's origin).
    r0, p0 = _metacarpal_angles(hand, torch.zeros(1, 3))
    assert abs(r0[0] - 23.3) < 0.5 and abs(p0[0] - 8.6) < 0.5
    # Twist turns the metacarpal about its own axis: its direction does not move.
    r1, p1 = _metacarpal_angles(hand, torch.tensor([[hi[0], 0.0, 0.0], [lo[0], 0.0, 0.0]]))
    np.testing.assert_allclose(r1, r0[0], atol=1e-3)
    np.testing.assert_allclose(p1, p0[0], atol=1e-3)
