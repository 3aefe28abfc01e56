"""Named hand poses in bone-local Euler angles (degrees: twist x, abduction y, flexion z).

Used by the demo, the docs, the grasp synthesizer (per-kind templates, scaled from open to
closed) and tests. Finger angles are typical grasp angles set by hand; the thumb angles (and, in
"tripod", the index and middle flexion) were then chosen on the default OpenHand by a small
in-limit search (thumb tip over the middle phalanges in "fist"/"point", opposed to the index in
"grasp"; the skin contacts of :data:`POSE_CONTACTS` for "pinch", "tripod" and "lateral": pad
points driven together with opposed pad normals, then closed until the measured skin gap is
about 0.3 mm; ``bench/hand_pose_search.py``) that also keeps the skin free of self-intersection.
``bench/hand_poses.py`` measures every pose (docs/hand.md).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from gshoi.errors import GshoiError
from gshoi.hand.topology import FINGER_JOINTS, PART_NAMES

_Deg3 = tuple[float, float, float]


def _finger(mcp: _Deg3, pip: _Deg3, dip: _Deg3) -> tuple[_Deg3, _Deg3, _Deg3]:
    return (mcp, pip, dip)


NAMED_POSES: dict[str, dict[str, tuple[_Deg3, _Deg3, _Deg3]]] = {
    "open": {},
    "fist": {
        "index": _finger((0, 0, 80), (0, 0, 90), (0, 0, 50)),
        "middle": _finger((0, 0, 82), (0, 0, 90), (0, 0, 50)),
        "ring": _finger((0, 0, 82), (0, 0, 90), (0, 0, 50)),
        "pinky": _finger((0, 0, 82), (0, 0, 88), (0, 0, 50)),
        "thumb": _finger((-7, 10, 3), (4, 6, 48), (3, -3, 79)),
    },
    "pinch": {  # pulp pinch: thumb pad on index pad (skin contact, bench/hand_poses.py)
        "index": _finger((0, 0, 35), (0, 0, 40), (0, 0, 20)),
        "middle": _finger((0, 0, 30), (0, 0, 40), (0, 0, 20)),
        "ring": _finger((0, 0, 35), (0, 0, 45), (0, 0, 25)),
        "pinky": _finger((0, 0, 40), (0, 0, 50), (0, 0, 25)),
        "thumb": _finger((-0.3, -8.3, 25.0), (-8, -4.8, 16.3), (-4, -4, 4.5)),
    },
    "tripod": {  # thumb pad between the index and middle pads, touching both
        "index": _finger((0, 6, 39.5), (0, 0, 35.6), (0, 0, 10)),
        "middle": _finger((0, -3.2, 37), (0, 0, 71.3), (0, 0, -5)),
        "ring": _finger((0, 0, 50), (0, 0, 60), (0, 0, 35)),
        "pinky": _finger((0, 0, 55), (0, 0, 65), (0, 0, 35)),
        "thumb": _finger((-9.9, -19.2, 35.3), (-8, -10, 21.2), (-4, 3.4, -15)),
    },
    "lateral": {  # key grip: thumb pad on the radial side of the index middle phalanx
        "index": _finger((0, 0, 60), (0, 0, 75), (0, 0, 45)),
        "middle": _finger((0, 0, 82), (0, 0, 90), (0, 0, 50)),
        "ring": _finger((0, 0, 82), (0, 0, 90), (0, 0, 50)),
        "pinky": _finger((0, 0, 82), (0, 0, 88), (0, 0, 50)),
        "thumb": _finger((1.7, -0.5, -6.4), (6.3, -10, 57.5), (-3.8, -4, 44.8)),
    },
    "hook": {  # fingers 2-5 hooked at PIP/DIP, MCP near straight, thumb extended out of the way
        "index": _finger((0, 0, 5), (0, 0, 90), (0, 0, 60)),
        "middle": _finger((0, 0, 5), (0, 0, 90), (0, 0, 60)),
        "ring": _finger((0, 0, 5), (0, 0, 90), (0, 0, 60)),
        "pinky": _finger((0, 0, 5), (0, 0, 88), (0, 0, 60)),
        "thumb": _finger((0, -15, -15), (0, 0, 0), (0, 0, 0)),
    },
    "grasp": {  # power grasp around a ~70 mm cylinder
        "index": _finger((0, 0, 45), (0, 0, 60), (0, 0, 35)),
        "middle": _finger((0, 0, 48), (0, 0, 62), (0, 0, 35)),
        "ring": _finger((0, 0, 50), (0, 0, 62), (0, 0, 35)),
        "pinky": _finger((0, 0, 52), (0, 0, 60), (0, 0, 35)),
        "thumb": _finger((15, 10, 10), (0, 0, 15), (0, 0, 30)),
    },
    "point": {
        "middle": _finger((0, 0, 80), (0, 0, 90), (0, 0, 50)),
        "ring": _finger((0, 0, 82), (0, 0, 90), (0, 0, 50)),
        "pinky": _finger((0, 0, 82), (0, 0, 88), (0, 0, 50)),
        "thumb": _finger((-7, 10, 3), (4, 6, 48), (3, -3, 79)),
    },
}


#: Skin contacts (part pairs, :data:`~gshoi.hand.topology.PART_NAMES`) each pose is made to close.
POSE_CONTACTS: dict[str, tuple[tuple[str, str], ...]] = {
    "pinch": (("thumb_distal", "index_distal"),),
    "tripod": (("thumb_distal", "index_distal"), ("thumb_distal", "middle_distal")),
    "lateral": (("thumb_distal", "index_middle"),),
}


def named_euler(name: str, dtype: torch.dtype = torch.float32) -> Tensor:
    """Euler angles [15, 3] (rad, MANO joint order 1…15) of a named right-hand pose."""
    if name not in NAMED_POSES:
        raise GshoiError(f"unknown pose {name!r}; choose one of {sorted(NAMED_POSES)}")
    euler = torch.zeros(15, 3, dtype=dtype)
    for finger, angles in NAMED_POSES[name].items():
        for k, a in zip(FINGER_JOINTS[finger], angles, strict=True):
            euler[k - 1] = torch.tensor([math.radians(v) for v in a], dtype=dtype)
    return euler


def named_pose(hand, name: str, global_orient: Tensor | None = None) -> Tensor:
    """Pose [16, 3] (axis-angle) of a named pose for ``hand`` (mirrored for a left hand)."""
    euler = named_euler(name)
    if getattr(hand, "side", "right") == "left":
        euler[:, :2] = -euler[:, :2]
    go = torch.zeros(3) if global_orient is None else global_orient
    return hand.euler_to_pose(euler, go)


def part_gap(hand, vertices: np.ndarray, part_a: str, part_b: str) -> float:
    """Signed skin gap (m) between two parts of a posed hand; negative = interpenetration depth.

    vertices: [V, 3] posed skin of ``hand``. Each part is closed by its convex hull (finger
    segments are convex but for the creases at their joints); the gap is the smaller of the two
    one-sided ones, min over one part's vertices and face centres of the signed distance to the
    other's hull. Resolution: the 3 mm skin mesh, so a gap is good to a few tenths of a mm.
    """
    import trimesh

    from gshoi.mesh import MeshSDF

    v = np.asarray(vertices, dtype=np.float64)
    faces, parts = hand.faces, hand.parts
    ids = {}
    for name in (part_a, part_b):
        if name not in PART_NAMES:
            raise GshoiError(f"unknown hand part {name!r}; choose one of {PART_NAMES}")
        ids[name] = PART_NAMES.index(name)
    gaps = []
    for p, q in ((part_a, part_b), (part_b, part_a)):
        hull = trimesh.convex.convex_hull(v[parts == ids[q]])
        own = (parts[faces] == ids[p]).all(1)
        samples = np.concatenate([v[parts == ids[p]], v[faces[own]].mean(1)])
        gaps.append(float(MeshSDF(hull.vertices, hull.faces).distance(samples).min()))
    return min(gaps)


#: Finger segments whose pairwise overlap :func:`interfinger_depth` measures.
_SEGMENTS = tuple(n for n in PART_NAMES if n.split("_")[0] in FINGER_JOINTS and n != "thumb_metacarpal")


def interfinger_depth(
    hand, vertices: np.ndarray, skip: tuple[tuple[str, str], ...] = ()
) -> tuple[float, str]:
    """Deepest skin interpenetration (m, >= 0) between segments of different fingers.

    vertices: [V, 3] posed skin. ``skip``: part pairs left out (a pose's intended contacts,
    measured by :func:`part_gap` instead). Returns the depth and the pair ("a/b"). Contact with
    the palm is not covered (see :func:`gshoi.mesh.buried_fraction`).
    """
    skipped = {frozenset(p) for p in skip}
    worst, pair = 0.0, ""
    for i, a in enumerate(_SEGMENTS):
        for b in _SEGMENTS[i + 1 :]:
            if a.split("_")[0] == b.split("_")[0] or frozenset((a, b)) in skipped:
                continue
            d = -part_gap(hand, vertices, a, b)
            if d > worst:
                worst, pair = d, f"{a}/{b}"
    return worst, pair


def close_contacts(
    hand,
    name: str,
    shape: Tensor | None = None,
    gap: float = 3e-4,
    scale_range: tuple[float, float] = (0.5, 1.5),
    iterations: int = 8,
) -> Tensor:
    """Euler angles [15, 3] of a contact pose closed to skin contact on another hand shape.

    The named angles were chosen on the default hand; on a hand of other proportions the pads
    meet a little early or late. Contact by contact (:data:`POSE_CONTACTS`), this scales one
    finger's angles by a factor in ``scale_range``, bisected until the contact's skin gap
    (:func:`part_gap`) is ``gap`` (m), clamped to the limits: the thumb's where the pose has one
    contact (pinch, lateral); where it has several (tripod), each finger's onto the thumb, which
    stays as named. shape: [21] (None = the default hand).
    """
    if name not in POSE_CONTACTS:
        raise GshoiError(
            f"pose {name!r} has no skin contacts to close; choose one of {sorted(POSE_CONTACTS)}"
        )
    e = named_euler(name, hand.limits.dtype)
    if getattr(hand, "side", "right") == "left":
        e[:, :2] = -e[:, :2]
    contacts = POSE_CONTACTS[name]
    for pair in contacts:
        finger = "thumb" if len(contacts) == 1 else next(p.split("_")[0] for p in pair if p[:5] != "thumb")
        rows = torch.tensor([k - 1 for k in FINGER_JOINTS[finger]])
        e = _close_one(hand, e, rows, pair, shape, gap, scale_range, iterations)
    return e


def _close_one(hand, base, rows, pair, shape, gap, scale_range, iterations) -> Tensor:
    """base [15, 3] with rows scaled by the factor that brings the pair's skin gap to ``gap``."""
    lim = hand.limits

    def at(s: float) -> Tensor:
        e = base.clone()
        e[rows] = torch.minimum(torch.maximum(base[rows] * s, lim[rows, :, 0]), lim[rows, :, 1])
        return e

    def contact_gap(s: float) -> float:
        pose = hand.euler_to_pose(at(s), torch.zeros(3, dtype=base.dtype)).unsqueeze(0)
        v = hand(pose, shape=None if shape is None else shape.reshape(1, -1), with_vertices=True).vertices[0]
        return part_gap(hand, v.detach().numpy(), *pair)

    # The gap falls as the finger closes and may rise again past the contact: take the first
    # crossing on a grid from the open end, then bisect it.
    grid = np.linspace(scale_range[0], scale_range[1], 11)
    gaps = [contact_gap(float(s)) for s in grid]
    below = [i for i, g in enumerate(gaps) if g <= gap]
    if not below:  # no contact in the range: the closest approach
        return at(float(grid[int(np.argmin(gaps))]))
    if below[0] == 0:
        return at(float(grid[0]))
    lo, hi = float(grid[below[0] - 1]), float(grid[below[0]])
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if contact_gap(mid) > gap else (lo, mid)
    return at(hi)
