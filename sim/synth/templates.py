"""Per-kind grasp templates: which pads oppose, the closed pose, which fingers close, the aperture.

A template is placed on an *antipodal pair* of the object (two surface points whose normals
oppose, :mod:`sim.synth.pairs`): the thumb's point goes to one end, the opposing point (the
index pad for a pinch, the middle phalanges for a power wrap) to the other, so the thumb is
opposed by construction. MuJoCo then closes the kind's fingers from a pre-shape that clears
the pair's width (:mod:`sim.synth.close`).

Keypoints are MediaPipe-ordered (``gshoi.hand.topology``): 4 thumb tip, 6–7 index PIP/DIP,
8 index tip, 10–11 middle PIP/DIP, 12 middle tip, 14–15 ring PIP/DIP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gshoi.errors import GshoiError
from gshoi.hand.poses import NAMED_POSES, named_euler
from gshoi.hand.topology import FINGER_JOINTS


@dataclass(frozen=True)
class GraspTemplate:
    """One grasp kind.

    ``pose`` names a :data:`gshoi.hand.poses.NAMED_POSES` entry, the closed shape; the thumb's
    point is the mean of ``side_a`` keypoints (the thumb tip; the palm for a power wrap) and the
    opposing point the mean of ``opposing`` keypoints. ``closing``
    fingers are ramped past the closed pose in MuJoCo until their contacts stop them; the other
    fingers keep their pre-shape. ``width`` is the range of pair widths (m) the kind takes.
    ``palm_facing`` is the least cosine between the palm normal and the direction to the pair's
    centre (power grasps wrap the palm round the part; fingertip grasps do not need to).
    """

    kind: str
    pose: str
    opposing: tuple[int, ...]
    closing: tuple[str, ...]
    width: tuple[float, float]
    palm_facing: float = -1.0
    mode: str = "antipodal"  # or "wrap": the palm on p1, the fingers curling round the part's section
    section: bool = False  # pairs across the whole section (wrap) instead of the first wall
    palm_gap: float = 0.012  # wrap: palm keypoints' distance from the surface (m)
    pre_scale: float = 0.35  # wrap: the pre-shape is the closed pose times this
    thumb_pre: tuple[float, float, float] | None = None  # wrap: thumb CMC Euler (deg) of the pre-shape
    side_a: tuple[int, ...] = (4,)  # keypoints whose mean goes to p1 (the thumb tip by default)
    pad: float = 0.014  # skin between the two sides' keypoints and the surface, both together (m)
    clearance: float = 0.012  # pre-shape aperture beyond the width (m)
    over_close: float = 0.5  # flexion (rad) the closing targets go past the closed pose
    min_contacts: int = 2  # touching parts (thumb, fingers, palm) after closing
    hold_margin: float = 0.5e-3  # closing's final contact margin (m); 0: every pad already touching
    needs: tuple[str, ...] = ("thumb",)  # parts that must touch after closing
    stop_at_contact: bool = False  # closing: a finger stops where it first touches (close.close_hand)

    def closed_euler(self, side: str = "right") -> torch.Tensor:
        """[15, 3] (rad) closed pose, mirrored for a left hand."""
        if self.pose not in NAMED_POSES:
            raise GshoiError(f"grasp template {self.kind!r}: unknown named pose {self.pose!r}")
        e = named_euler(self.pose, torch.float64)
        if side == "left":
            e[:, :2] = -e[:, :2]
        return e

    def pre_shape(self, side: str = "right") -> torch.Tensor:
        """[15, 3] wrap pre-shape: the closed pose times ``pre_scale``, the thumb out of the way."""
        e = self.closed_euler(side) * self.pre_scale
        if self.thumb_pre is not None:
            t = torch.tensor([float(np.radians(v)) for v in self.thumb_pre], dtype=e.dtype)
            if side == "left":
                t[:2] = -t[:2]
            e[FINGER_JOINTS["thumb"][0] - 1] = t
        return e

    def closing_mask(self) -> np.ndarray:
        """[15] bool: joints of the closing fingers (MANO order 1…15)."""
        m = np.zeros(15, bool)
        for f in self.closing:
            m[np.asarray(FINGER_JOINTS[f]) - 1] = True
        return m


ALL_FINGERS = ("thumb", "index", "middle", "ring", "pinky")

TEMPLATES: dict[str, GraspTemplate] = {
    t.kind: t
    for t in (
        GraspTemplate(
            "power",
            "grasp",
            (11, 12, 15, 16),
            ALL_FINGERS,
            (0.03, 0.085),
            mode="wrap",
            palm_gap=0.014,
            section=True,
            thumb_pre=(0.0, 30.0, -20.0),
        ),
        GraspTemplate(
            "precision",
            "tripod",
            (8, 12),
            ("thumb", "index", "middle"),
            (0.015, 0.07),
            min_contacts=3,
            needs=("thumb", "index", "middle"),
            hold_margin=0.0,
            stop_at_contact=True,
        ),
        GraspTemplate(
            "pinch",
            "pinch",
            (8,),
            ("thumb", "index"),
            (0.0015, 0.05),
            needs=("thumb", "index"),
            hold_margin=0.0,
            stop_at_contact=True,
        ),
        GraspTemplate(
            "lateral",
            "lateral",
            (6, 7),
            ("thumb",),
            (0.0015, 0.03),
            needs=("thumb", "index"),
            hold_margin=0.0,
            stop_at_contact=True,
        ),
        GraspTemplate(
            "hook",
            "hook",
            (11, 15),
            ALL_FINGERS,
            (0.008, 0.035),
            mode="wrap",
            palm_gap=0.02,
            thumb_pre=(0.0, 30.0, -20.0),
        ),
    )
}
GRASP_KINDS: tuple[str, ...] = tuple(TEMPLATES)


def template(kind: str) -> GraspTemplate:
    if kind not in TEMPLATES:
        raise GshoiError(f"unknown grasp kind {kind!r}; choose from {', '.join(GRASP_KINDS)}")
    return TEMPLATES[kind]
