"""Hand topology: joint and keypoint orders, the kinematic tree, fingers, bones, limits.

This module is the single owner of every ordering convention in gshoi.

* **MANO order** (16 joints): 0 wrist; 1–3 index (MCP, PIP, DIP); 4–6 middle; 7–9 pinky;
  10–12 ring; 13–15 thumb (CMC, MCP, IP). A pose is 16 axis-angle rotations in this order:
  the global orientation, then the 15 finger joints.
* **MANO+tips order** (21 points): the 16 joints, then the tips of thumb, index, middle,
  ring, pinky (GeneOH's keypoints).
* **MediaPipe order** (21 keypoints, what trackers and gshoi's ``keypoints`` use): wrist;
  thumb CMC, MCP, IP, tip; index MCP, PIP, DIP, tip; middle …; ring …; pinky ….
* **Bones**: the 20 edges of the MediaPipe tree; bone ``b`` (1…20) ends at keypoint ``b``.

Bone-local frames put *flexion on z*: a joint's local rotation is the intrinsic Euler
``Rx(twist) @ Ry(abduction) @ Rz(flexion)``; positive flexion bends towards the palm.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import radians

import numpy as np

NUM_JOINTS = 16
NUM_KEYPOINTS = 21
#: Keypoints (MediaPipe order) fixed to the palm: wrist, thumb CMC and the four MCPs; they
#: move rigidly with the wrist, so a Kabsch fit of them gives the global pose.
PALM_KEYPOINTS = (0, 1, 5, 9, 13, 17)
NUM_BONES = 20
EULER_CONVENTION = "XYZ"

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")

MANO_JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "index_mcp", "index_pip", "index_dip",
    "middle_mcp", "middle_pip", "middle_dip",
    "pinky_mcp", "pinky_pip", "pinky_dip",
    "ring_mcp", "ring_pip", "ring_dip",
    "thumb_cmc", "thumb_mcp", "thumb_ip",
)  # fmt: skip
MANO_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)

#: MANO joint indices of each finger, proximal to distal.
FINGER_JOINTS: dict[str, tuple[int, int, int]] = {
    "thumb": (13, 14, 15),
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "ring": (10, 11, 12),
    "pinky": (7, 8, 9),
}

#: Tip names in MANO+tips order (indices 16…20).
TIP_NAMES: tuple[str, ...] = tuple(f"{f}_tip" for f in FINGERS)
MANO21_NAMES: tuple[str, ...] = MANO_JOINT_NAMES + TIP_NAMES
#: MANO vertex ids commonly used as fingertips (thumb, index, middle, ring, pinky).
MANO_TIP_VERTEX_IDS: tuple[int, ...] = (745, 317, 444, 556, 673)

KEYPOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)  # fmt: skip
KEYPOINT_PARENTS: tuple[int, ...] = (
    -1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19,
)  # fmt: skip

#: keypoints = mano21[KEYPOINTS_FROM_MANO21]: MediaPipe order from MANO+tips order.
KEYPOINTS_FROM_MANO21: np.ndarray = np.array([MANO21_NAMES.index(n) for n in KEYPOINT_NAMES], dtype=np.int64)
#: mano21 = keypoints[MANO21_FROM_KEYPOINTS].
MANO21_FROM_KEYPOINTS: np.ndarray = np.array([KEYPOINT_NAMES.index(n) for n in MANO21_NAMES], dtype=np.int64)
#: For each MANO joint, its keypoint index in MediaPipe order.
KEYPOINT_OF_JOINT: np.ndarray = MANO21_FROM_KEYPOINTS[:NUM_JOINTS].copy()

#: Keypoint indices (MediaPipe) of each finger, base to tip (the CMC/MCP first).
FINGER_KEYPOINTS: dict[str, tuple[int, int, int, int]] = {
    f: tuple(KEYPOINT_NAMES.index(n) for n in KEYPOINT_NAMES if n.startswith(f + "_"))  # type: ignore[misc]
    for f in FINGERS
}

_BONE_SUFFIX = {
    "thumb": ("carpal", "metacarpal", "proximal", "distal"),
    "other": ("metacarpal", "proximal", "middle", "distal"),
}
#: Bone b (index b−1 here) joins KEYPOINT_PARENTS[b] → b.
BONE_NAMES: tuple[str, ...] = tuple(
    f"{f}_{s}" for f in FINGERS for s in _BONE_SUFFIX["thumb" if f == "thumb" else "other"]
)
BONE_CHILD_KEYPOINT: np.ndarray = np.arange(1, NUM_KEYPOINTS, dtype=np.int64)
BONE_PARENT_KEYPOINT: np.ndarray = np.array(KEYPOINT_PARENTS[1:], dtype=np.int64)

#: The paper's 17 anatomical parts (Eq. 3). Part 0 carpal, 1 palm; part 1 + k (k = 1…15)
#: is the segment distal to MANO joint k (e.g. part of joint 1 = index proximal phalanx).
_SEGMENT_OF_JOINT_KIND = {
    "mcp": "proximal", "pip": "middle", "dip": "distal", "cmc": "metacarpal", "ip": "distal",
}  # fmt: skip


def _part_name(k: int) -> str:
    finger, kind = MANO_JOINT_NAMES[k].split("_")
    if finger == "thumb" and kind == "mcp":
        return "thumb_proximal"
    return f"{finger}_{_SEGMENT_OF_JOINT_KIND[kind]}"


PART_NAMES: tuple[str, ...] = ("carpal", "palm") + tuple(_part_name(k) for k in range(1, 16))
NUM_PARTS = len(PART_NAMES)
PART_OF_JOINT: dict[int, int] = {k: 1 + k for k in range(1, NUM_JOINTS)}
PART_OF_JOINT[0] = 0
#: Parent part of each part (hierarchical): carpal → palm → proximal → middle → distal.
PART_PARENTS: tuple[int, ...] = (-1, 0) + tuple(
    1 if MANO_PARENTS[k] == 0 else 1 + MANO_PARENTS[k] for k in range(1, NUM_JOINTS)
)
# The thumb's metacarpal part hangs off the carpal region, not the palm.
PART_PARENTS = tuple(0 if i == PART_OF_JOINT[13] else p for i, p in enumerate(PART_PARENTS))


@dataclass(frozen=True)
class JointLimit:
    """Per-joint range of the bone-local Euler angles (rad): x twist, y abduction, z flexion."""

    twist: tuple[float, float]
    abduction: tuple[float, float]
    flexion: tuple[float, float]

    def as_array(self) -> np.ndarray:
        """[3, 2] (lo, hi) for x, y, z."""
        return np.array([self.twist, self.abduction, self.flexion], dtype=np.float64)


def _deg(lo: float, hi: float) -> tuple[float, float]:
    return (radians(lo), radians(hi))


# Anatomical active ranges of motion (degrees), rounded from clinical tables (e.g. the
# AAOS normal ranges: MCP flexion 0–90, PIP 0–100, DIP 0–80, thumb IP −10–80) and kept a
# little conservative on abduction so that neighbouring fingers do not cross.
_FINGER_LIMITS = {
    "mcp": JointLimit(twist=_deg(-8, 8), abduction=_deg(-18, 18), flexion=_deg(-20, 90)),
    "pip": JointLimit(twist=_deg(-4, 4), abduction=_deg(-4, 4), flexion=_deg(0, 100)),
    "dip": JointLimit(twist=_deg(-4, 4), abduction=_deg(-4, 4), flexion=_deg(-5, 80)),
}
# Thumb. Published ranges (active, degrees):
# * TMC (CMC), bone kinematics, total arcs: flexion-extension 53, abduction-adduction 42, axial
#   rotation 17 (Cooney et al. 1981, J Bone Joint Surg Am 63(9):1371, 19 subjects, biplane
#   radiographs); 41 / 51 / 21 (Goubier et al. 2009, Chir Main 28:297, 200 hands, optoelectronic).
# * Clinical goniometry from the thumb alongside the index: palmar abduction 0-70 (AAOS), 0-45
#   (e-hand.com reference values), anteposition 61 (50-71); radial abduction 0-60 (e-hand.com),
#   63 (53-71); CMC flexion 15 past the index (AAOS). Barakat et al. 2013 (Hand 8(2):179,
#   100 subjects) give the 61 / 63 and MCP flexion 60 (43-70), extension 8; IP 88 / 12.
# * MCP flexion 0-50 (AAOS), 0-55 with 10 hyperextension (e-hand.com); IP 0-80, 15-20 hyper.
# OpenHand's CMC frame (anatomy.rest_skeleton) is the metacarpal axis x with the pad direction
# y rolled THUMB_PAD_ROLL_DEG = 50 from the palm normal towards the fingers, and the rest thumb
# already sits at 23 deg radial and 9 deg palmar abduction from the index metacarpal. Hence
# twist = axial rotation (negative = pronation, the pad turns towards the fingers); for small
# angles, flexion z = 0.77 F + 0.64 A and abduction y = 0.64 F - 0.77 A, where F is anatomical
# flexion (across the palm, towards the index) and A palmar abduction, both from the rest.
# Mapped from the clinical ranges (F from -37: radial abduction to 60; to +38: 15 past the index;
# A from -9 to +55): pure palmar abduction 55 is (flex 35, abd -42), radial abduction to 60 is
# (flex -28, abd -24), full opposition (A 55, F 20) is (flex 50, abd -29). The box below covers
# these; as an axis-aligned box in axes 50 deg off the anatomical ones its corners reach
# combinations no thumb makes (e.g. abd 35 with flex -30: 30 deg behind the palm plane, as the
# old box's corners did). Twist stays +-20 (a 40 deg arc, above the 17-21 measured at the TMC
# alone, since the model lumps the thumb's conjunct pronation at the CMC). MCP abduction and twist
# keep their earlier conservative values (no source found); see docs/hand.md.
_THUMB_LIMITS = {
    "cmc": JointLimit(twist=_deg(-20, 20), abduction=_deg(-45, 35), flexion=_deg(-30, 60)),
    "mcp": JointLimit(twist=_deg(-8, 8), abduction=_deg(-10, 10), flexion=_deg(-10, 60)),
    "ip": JointLimit(twist=_deg(-4, 4), abduction=_deg(-4, 4), flexion=_deg(-15, 85)),
}


def joint_limits() -> np.ndarray:
    """Limits of the 15 finger joints (MANO order 1…15): [15, 3, 2] (lo, hi) in rad.

    Right hand. For a left hand (mirrored model) twist and abduction change sign; see
    :func:`mirror_limits`.
    """
    out = np.zeros((NUM_JOINTS - 1, 3, 2))
    for k in range(1, NUM_JOINTS):
        finger, kind = MANO_JOINT_NAMES[k].split("_")
        table = _THUMB_LIMITS if finger == "thumb" else _FINGER_LIMITS
        out[k - 1] = table[kind].as_array()
    return out


def mirror_limits(limits: np.ndarray) -> np.ndarray:
    """Limits [..., 3, 2] of a hand mirrored through its z = 0 plane: x and y negate."""
    out = limits.copy()
    out[..., :2, :] = -limits[..., :2, ::-1]
    return out


def finger_of_joint(k: int) -> str | None:
    """Finger name of MANO joint k, None for the wrist."""
    if k == 0:
        return None
    return MANO_JOINT_NAMES[k].split("_")[0]
