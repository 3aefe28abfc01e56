"""Shared hardware constants: the LEAP hand's joint order, which trackers, retargeting and servo hands share.

Servo IDs 0–15 follow this order; angles are radians with 0 = flat hand (servo at 2048 ticks = π rad).
"""

LEAP_JOINT_NAMES = (
    "index_abd", "index_mcp", "index_pip", "index_dip",
    "middle_abd", "middle_mcp", "middle_pip", "middle_dip",
    "ring_abd", "ring_mcp", "ring_pip", "ring_dip",
    "thumb_cmc", "thumb_axl", "thumb_mcp", "thumb_ipl",
)  # fmt: skip
NUM_LEAP_JOINTS = 16
