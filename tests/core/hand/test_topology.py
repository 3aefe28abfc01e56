"""gshoi.hand.topology: orderings, trees, bones, parts and joint limits.

Expectations are written out independently (names, finger layout, anatomical ranges)
rather than derived from the module's own tables.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from gshoi.hand.topology import (
    BONE_CHILD_KEYPOINT,
    BONE_NAMES,
    BONE_PARENT_KEYPOINT,
    EULER_CONVENTION,
    FINGER_JOINTS,
    FINGER_KEYPOINTS,
    FINGERS,
    KEYPOINT_NAMES,
    KEYPOINT_OF_JOINT,
    KEYPOINT_PARENTS,
    KEYPOINTS_FROM_MANO21,
    MANO21_FROM_KEYPOINTS,
    MANO21_NAMES,
    MANO_JOINT_NAMES,
    MANO_PARENTS,
    NUM_BONES,
    NUM_JOINTS,
    NUM_KEYPOINTS,
    NUM_PARTS,
    PART_NAMES,
    PART_OF_JOINT,
    PART_PARENTS,
    TIP_NAMES,
    finger_of_joint,
    joint_limits,
    mirror_limits,
)

# Written out by hand from the docstring conventions.
MANO_ORDER = [
    "wrist",
    "index_mcp", "index_pip", "index_dip",
    "middle_mcp", "middle_pip", "middle_dip",
    "pinky_mcp", "pinky_pip", "pinky_dip",
    "ring_mcp", "ring_pip", "ring_dip",
    "thumb_cmc", "thumb_mcp", "thumb_ip",
]  # fmt: skip
TIPS_ORDER = ["thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip"]
MEDIAPIPE_ORDER = ["wrist"] + [
    f"{finger}_{kind}"
    for finger, kinds in [
        ("thumb", ("cmc", "mcp", "ip", "tip")),
        ("index", ("mcp", "pip", "dip", "tip")),
        ("middle", ("mcp", "pip", "dip", "tip")),
        ("ring", ("mcp", "pip", "dip", "tip")),
        ("pinky", ("mcp", "pip", "dip", "tip")),
    ]
    for kind in kinds
]


def _rot(axes: str, angles) -> np.ndarray:
    """Intrinsic product of elementary rotations, built by hand."""
    out = np.eye(3)
    for axis, t in zip(axes, angles, strict=True):
        c, s = math.cos(t), math.sin(t)
        R = {
            "x": [[1, 0, 0], [0, c, -s], [0, s, c]],
            "y": [[c, 0, s], [0, 1, 0], [-s, 0, c]],
            "z": [[c, -s, 0], [s, c, 0], [0, 0, 1]],
        }[axis]
        out = out @ np.array(R)
    return out


def _assert_tree(parents, root: int = 0) -> None:
    """Single root, parents precede children (hence acyclic and connected)."""
    assert parents[root] == -1
    assert sum(p == -1 for p in parents) == 1
    for child, parent in enumerate(parents):
        if child != root:
            assert 0 <= parent < child, (child, parent)


def _ancestors(parents, i: int) -> list[int]:
    chain, seen = [], set()
    while parents[i] != -1:
        assert i not in seen, f"cycle through {i}"
        seen.add(i)
        i = parents[i]
        chain.append(i)
    return chain


# --------------------------------------------------------------------------------------
# Orders and permutations
# --------------------------------------------------------------------------------------


def test_counts():
    assert (NUM_JOINTS, NUM_KEYPOINTS, NUM_BONES, NUM_PARTS) == (16, 21, 20, 17)
    assert len(MANO_JOINT_NAMES) == len(MANO_PARENTS) == NUM_JOINTS
    assert len(MANO21_NAMES) == len(KEYPOINT_NAMES) == len(KEYPOINT_PARENTS) == NUM_KEYPOINTS
    assert FINGERS == ("thumb", "index", "middle", "ring", "pinky")
    assert EULER_CONVENTION == "XYZ"


def test_names_match_documented_orders():
    assert list(MANO_JOINT_NAMES) == MANO_ORDER
    assert list(TIP_NAMES) == TIPS_ORDER
    assert list(MANO21_NAMES) == MANO_ORDER + TIPS_ORDER
    assert list(KEYPOINT_NAMES) == MEDIAPIPE_ORDER
    assert len(set(MANO21_NAMES)) == len(set(KEYPOINT_NAMES)) == 21
    assert set(MANO21_NAMES) == set(KEYPOINT_NAMES)


def test_permutations_are_inverse():
    fwd, inv = KEYPOINTS_FROM_MANO21, MANO21_FROM_KEYPOINTS
    assert fwd.shape == inv.shape == (21,)
    assert np.issubdtype(fwd.dtype, np.integer) and np.issubdtype(inv.dtype, np.integer)
    assert sorted(fwd.tolist()) == list(range(21))
    assert sorted(inv.tolist()) == list(range(21))
    np.testing.assert_array_equal(fwd[inv], np.arange(21))
    np.testing.assert_array_equal(inv[fwd], np.arange(21))


def test_permutation_reorders_data():
    rng = np.random.default_rng(0)
    mano21 = rng.normal(size=(4, 21, 3))
    keypoints = mano21[:, KEYPOINTS_FROM_MANO21]
    for i, name in enumerate(MEDIAPIPE_ORDER):
        np.testing.assert_array_equal(keypoints[:, i], mano21[:, MANO21_NAMES.index(name)])
    np.testing.assert_array_equal(keypoints[:, MANO21_FROM_KEYPOINTS], mano21)


def test_names_align_under_mapping():
    for i in range(21):
        assert KEYPOINT_NAMES[i] == MANO21_NAMES[KEYPOINTS_FROM_MANO21[i]]
        assert MANO21_NAMES[i] == KEYPOINT_NAMES[MANO21_FROM_KEYPOINTS[i]]


def test_keypoint_of_joint():
    assert KEYPOINT_OF_JOINT.shape == (NUM_JOINTS,)
    assert len(set(KEYPOINT_OF_JOINT.tolist())) == NUM_JOINTS
    for k in range(NUM_JOINTS):
        assert KEYPOINT_NAMES[KEYPOINT_OF_JOINT[k]] == MANO_JOINT_NAMES[k]
        assert KEYPOINTS_FROM_MANO21[KEYPOINT_OF_JOINT[k]] == k
    # Tips are exactly the keypoints no joint maps to.
    tips = sorted(set(range(21)) - set(KEYPOINT_OF_JOINT.tolist()))
    assert tips == [4, 8, 12, 16, 20]
    assert all(KEYPOINT_NAMES[t].endswith("_tip") for t in tips)


# --------------------------------------------------------------------------------------
# Kinematic trees
# --------------------------------------------------------------------------------------


def test_mano_parents_is_tree():
    _assert_tree(MANO_PARENTS)
    # Hand-written expectation: each finger chain hangs from the wrist.
    expected = {
        "index_mcp": "wrist", "index_pip": "index_mcp", "index_dip": "index_pip",
        "middle_mcp": "wrist", "middle_pip": "middle_mcp", "middle_dip": "middle_pip",
        "pinky_mcp": "wrist", "pinky_pip": "pinky_mcp", "pinky_dip": "pinky_pip",
        "ring_mcp": "wrist", "ring_pip": "ring_mcp", "ring_dip": "ring_pip",
        "thumb_cmc": "wrist", "thumb_mcp": "thumb_cmc", "thumb_ip": "thumb_mcp",
    }  # fmt: skip
    for k in range(1, NUM_JOINTS):
        assert MANO_JOINT_NAMES[MANO_PARENTS[k]] == expected[MANO_JOINT_NAMES[k]]


def test_keypoint_parents_is_tree():
    _assert_tree(KEYPOINT_PARENTS)
    for i in range(1, 21):
        child, parent = KEYPOINT_NAMES[i], KEYPOINT_NAMES[KEYPOINT_PARENTS[i]]
        if parent == "wrist":
            assert child.endswith(("_mcp", "_cmc")) and child != "thumb_mcp"
        else:
            assert child.split("_")[0] == parent.split("_")[0]  # same finger
    # Tips are leaves, everything else has a child.
    has_child = set(KEYPOINT_PARENTS[1:])
    for i, name in enumerate(KEYPOINT_NAMES):
        assert (i in has_child) != name.endswith("_tip")


def test_mano_and_keypoint_parents_agree():
    for k in range(1, NUM_JOINTS):
        kp = KEYPOINT_OF_JOINT[k]
        assert KEYPOINT_PARENTS[kp] == KEYPOINT_OF_JOINT[MANO_PARENTS[k]]
    assert KEYPOINT_PARENTS[KEYPOINT_OF_JOINT[0]] == -1


def test_fingers_have_three_joints_and_a_tip():
    assert set(FINGER_JOINTS) == set(FINGERS) == set(FINGER_KEYPOINTS)
    covered = []
    for finger in FINGERS:
        joints = FINGER_JOINTS[finger]
        assert len(joints) == 3
        # Proximal to distal: a chain from the wrist.
        assert MANO_PARENTS[joints[0]] == 0
        assert MANO_PARENTS[joints[1]] == joints[0]
        assert MANO_PARENTS[joints[2]] == joints[1]
        for j in joints:
            assert MANO_JOINT_NAMES[j].startswith(finger + "_")
            assert finger_of_joint(j) == finger
        covered.extend(joints)
        kps = FINGER_KEYPOINTS[finger]
        assert len(kps) == 4
        assert [KEYPOINT_OF_JOINT[j] for j in joints] == list(kps[:3])
        assert KEYPOINT_NAMES[kps[3]] == f"{finger}_tip"
        assert KEYPOINT_PARENTS[kps[0]] == 0
        for a, b in itertools.pairwise(kps):
            assert KEYPOINT_PARENTS[b] == a
    assert sorted(covered) == list(range(1, NUM_JOINTS))
    assert finger_of_joint(0) is None


# --------------------------------------------------------------------------------------
# Bones and parts
# --------------------------------------------------------------------------------------


def test_bones():
    assert len(BONE_NAMES) == NUM_BONES == 20
    assert len(set(BONE_NAMES)) == 20
    np.testing.assert_array_equal(BONE_CHILD_KEYPOINT, np.arange(1, 21))
    np.testing.assert_array_equal(BONE_PARENT_KEYPOINT, np.array(KEYPOINT_PARENTS[1:]))
    for b in range(1, 21):
        name = BONE_NAMES[b - 1]
        parent, child = BONE_PARENT_KEYPOINT[b - 1], BONE_CHILD_KEYPOINT[b - 1]
        assert child == b and parent == KEYPOINT_PARENTS[b]
        # The bone belongs to the finger of the keypoint it ends at.
        assert name.split("_")[0] == KEYPOINT_NAMES[b].split("_")[0]
    # Distal bones end at the tips.
    for finger in FINGERS:
        assert BONE_NAMES[FINGER_KEYPOINTS[finger][3] - 1] == f"{finger}_distal"


def test_parts():
    assert len(PART_NAMES) == NUM_PARTS == 17
    assert len(set(PART_NAMES)) == 17
    assert PART_NAMES[:2] == ("carpal", "palm")
    assert len(PART_PARENTS) == 17
    assert PART_PARENTS[0] == -1
    assert sum(p == -1 for p in PART_PARENTS) == 1
    for i in range(1, 17):
        assert 0 <= PART_PARENTS[i] < 17
        chain = _ancestors(PART_PARENTS, i)
        assert chain[-1] == 0, (i, chain)
    # Parts of joints: each finger joint has its own part, distinct from carpal/palm.
    assert PART_OF_JOINT[0] == 0
    finger_parts = [PART_OF_JOINT[k] for k in range(1, NUM_JOINTS)]
    assert len(set(finger_parts)) == 15 and 0 not in finger_parts and 1 not in finger_parts
    for k in range(1, NUM_JOINTS):
        assert PART_NAMES[PART_OF_JOINT[k]].split("_")[0] == finger_of_joint(k)
    # Within a finger, the segment of a child joint hangs from its parent joint's segment.
    for finger in FINGERS:
        j0, j1, j2 = FINGER_JOINTS[finger]
        assert PART_PARENTS[PART_OF_JOINT[j1]] == PART_OF_JOINT[j0]
        assert PART_PARENTS[PART_OF_JOINT[j2]] == PART_OF_JOINT[j1]
        assert PART_PARENTS[PART_OF_JOINT[j0]] in (0, 1)


# --------------------------------------------------------------------------------------
# Joint limits
# --------------------------------------------------------------------------------------


def test_joint_limits_shape_and_order():
    lim = joint_limits()
    assert lim.shape == (15, 3, 2)
    assert lim.dtype == np.float64
    assert np.isfinite(lim).all()
    assert (lim[..., 0] < lim[..., 1]).all()
    # The flat hand (all zeros) is inside the limits.
    assert (lim[..., 0] <= 0).all() and (lim[..., 1] >= 0).all()
    # Radians, not degrees: nothing beyond a half turn.
    assert (np.abs(lim) <= math.pi).all()
    # Fresh array each call (callers may modify it).
    lim[:] = 0
    assert (joint_limits()[..., 1] > 0).all()


@pytest.mark.parametrize(("kind", "max_deg"), [("mcp", 100.0), ("pip", 120.0), ("dip", 90.0), ("ip", 90.0)])
def test_flexion_upper_limits_anatomical(kind, max_deg):
    lim = joint_limits()
    rows = [k - 1 for k in range(1, NUM_JOINTS) if MANO_JOINT_NAMES[k].endswith("_" + kind)]
    assert rows
    flex_hi = np.degrees(lim[rows, 2, 1])
    assert (flex_hi <= max_deg).all(), flex_hi
    # Fingers bend substantially towards the palm.
    assert (flex_hi >= 45.0).all(), flex_hi
    # Hyperextension (negative flexion) is small.
    assert (np.degrees(lim[rows, 2, 0]) >= -30.0).all()


def test_twist_and_abduction_small_for_hinge_joints():
    lim = np.degrees(joint_limits())
    for k in range(1, NUM_JOINTS):
        name = MANO_JOINT_NAMES[k]
        if name.endswith(("_pip", "_dip", "_ip")):
            # Hinge joints: little twist and abduction.
            assert (np.abs(lim[k - 1, :2]) <= 15.0).all(), name


def test_mirror_limits():
    lim = joint_limits()
    m = mirror_limits(lim)
    assert m.shape == lim.shape
    np.testing.assert_array_equal(mirror_limits(m), lim)  # involution
    # x (twist) and y (abduction): the interval negates, [lo, hi] → [−hi, −lo].
    np.testing.assert_array_equal(m[:, :2, 0], -lim[:, :2, 1])
    np.testing.assert_array_equal(m[:, :2, 1], -lim[:, :2, 0])
    # z (flexion) unchanged.
    np.testing.assert_array_equal(m[:, 2], lim[:, 2])
    assert (m[..., 0] < m[..., 1]).all()
    # The input is not modified.
    np.testing.assert_array_equal(lim, joint_limits())
    # Works on any leading shape.
    batch = np.stack([lim, lim * 0.5])
    np.testing.assert_array_equal(mirror_limits(batch)[1], mirror_limits(lim * 0.5))


def test_mirror_limits_matches_reflection_of_angles():
    # Mirroring through z = 0 (M = diag(1, 1, −1)) maps Rx(a)Ry(b)Rz(c) to
    # Rx(−a)Ry(−b)Rz(c): a sample inside the right-hand limits, with x and y negated,
    # lies inside the mirrored limits.
    rng = np.random.default_rng(1)
    M = np.diag([1.0, 1.0, -1.0])
    for a, b, c in rng.uniform(-1, 1, size=(5, 3)):
        np.testing.assert_allclose(M @ _rot("xyz", (a, b, c)) @ M, _rot("xyz", (-a, -b, c)), atol=1e-14)
    lim = joint_limits()
    m = mirror_limits(lim)
    u = rng.uniform(size=(100, 15, 3))
    sample = lim[..., 0] + u * (lim[..., 1] - lim[..., 0])
    mirrored = sample * np.array([-1.0, -1.0, 1.0])
    assert ((mirrored >= m[..., 0]) & (mirrored <= m[..., 1])).all()
