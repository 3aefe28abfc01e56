"""What a hand model is made of, for people: bone lengths, finger totals against published
adult means, keypoint names and joint limits (``gshoi hand info``)."""

from __future__ import annotations


def hand_info(model: str = "openhand", side: str = "right") -> dict:
    """Bone lengths, finger totals, keypoint names and joint limits of a hand model."""
    import math

    from gshoi.hand import load_hand
    from gshoi.hand.anatomy import PUBLISHED_FINGER_LENGTH_MM
    from gshoi.hand.topology import KEYPOINT_NAMES, KEYPOINT_PARENTS, MANO_JOINT_NAMES

    hand = load_hand(model, side)
    kp = hand.rest_keypoints()
    par = list(KEYPOINT_PARENTS[1:])
    lengths = (kp[1:] - kp[par]).norm(dim=-1).tolist()
    bones = {}
    for b, L in enumerate(lengths, start=1):
        bones[f"{KEYPOINT_NAMES[par[b - 1]]}->{KEYPOINT_NAMES[b]}"] = round(L * 1e3, 2)
    fingers = {}
    for f in ("thumb", "index", "middle", "ring", "pinky"):
        ids = [i for i, n in enumerate(KEYPOINT_NAMES) if n.startswith(f + "_")]
        phalanges = ids[-3:] if f != "thumb" else ids[-2:]  # bones ending at these keypoints
        total = sum(lengths[i - 1] for i in phalanges) * 1e3
        male, female = PUBLISHED_FINGER_LENGTH_MM[f]
        fingers[f] = {
            "phalanges_mm": round(total, 2),
            "published_mean_mm": round(0.5 * (male + female), 2),
            "published_male_female_mm": [male, female],
        }
    limits = {
        MANO_JOINT_NAMES[k]: {
            axis: [round(math.degrees(float(lo)), 1), round(math.degrees(float(hi)), 1)]
            for axis, (lo, hi) in zip(
                ("twist_x", "abduction_y", "flexion_z"), hand.limits[k - 1].tolist(), strict=True
            )
        }
        for k in range(1, 16)
    }
    return {
        "model": getattr(hand, "name", model),
        "side": hand.side,
        "vertices": hand.num_vertices,
        "faces": len(hand.faces),
        "shape_dim": hand.shape_dim,
        "keypoint_names": list(KEYPOINT_NAMES),
        "bone_lengths_mm": bones,
        "finger_lengths": fingers,
        "joint_limits_deg": limits,
    }
