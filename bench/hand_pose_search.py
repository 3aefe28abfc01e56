"""The in-limit search that chose the contact poses' angles (gshoi/hand/poses.py). Prints JSON.

    python bench/hand_pose_search.py [--pose pinch|lateral|tripod] [--steps 600]

On the default OpenHand, float64. A finger's distal (or middle) segment is modelled by a point
on its axis, 60% of the way from its proximal joint (55% for the touched segment), and its pad
(the bone frame's y axis, palm side) or radial side (z). Adam on the free Euler angles, clamped
to the limits, with a small pull towards the start pose, minimises:

* ``pinch``: thumb pad point onto the index pad point, pad normals opposed; index, middle, ring,
  pinky at fixed angles (the thumb's 9 angles free);
* ``lateral``: thumb pad point onto the radial side of the index middle phalanx (index curled,
  others as in ``fist``; the thumb free);
* ``tripod``: axis points of the thumb, index and middle distal segments at contact distances
  (the sum of their radii), the index/middle ones no closer, the thumb pad facing them and clear of
  both middle phalanges; thumb, index and middle MCP flexion/abduction (abduction within ±6) and
  PIP/DIP flexion free.

After each solve the skin gap (:func:`gshoi.hand.poses.part_gap`) is measured and the modelled
radii corrected by the gap's excess over 0.3 mm; three rounds from the start pose (tripod: four,
each from where the last ended). The printed angles, rounded to 0.1°, are NAMED_POSES' (the
other fingers as listed above).
"""

from __future__ import annotations

import argparse
import json
import math

import torch

from gshoi.hand import OpenHand
from gshoi.hand.poses import POSE_CONTACTS, interfinger_depth, named_euler, part_gap
from gshoi.versions import with_versions

D = math.pi / 180
#: (proximal keypoint, distal keypoint, MANO joint of the bone frame) of the modelled segments.
_SEG = {
    ("thumb", "distal"): (3, 4, 15),
    ("index", "distal"): (7, 8, 3),
    ("middle", "distal"): (11, 12, 6),
    ("index", "middle"): (6, 7, 2),
    ("middle", "middle"): (10, 11, 5),
}


def _point(out, finger: str, seg: str, frac: float, side: int | None = None, r: float = 0.0):
    a, b, j = _SEG[(finger, seg)]
    k = out.keypoints[0]
    p = k[a] + frac * (k[b] - k[a])
    if side is None:
        return p, out.frames[0, j, :3, 1]
    ax = out.frames[0, j, :3, side]
    return p + r * ax, ax


#: The thumb of the earlier (open) pinch pose, where the pinch and tripod searches start.
_PINCH_START = {13: (11, -5, 19), 14: (2, -5, 20), 15: (0, 0, 32)}


def _start(name: str, fixed: dict[int, tuple[float, float, float]]) -> torch.Tensor:
    e = named_euler(name, torch.float64).clone()
    for k, v in fixed.items():
        e[k - 1] = torch.tensor(v, dtype=torch.float64) * D
    return e


def _solve(hand, e0, mask, lo, hi, cost, steps):
    e0 = torch.maximum(torch.minimum(e0, hi), lo)
    x = e0[mask].clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=0.01)
    for _ in range(steps):
        e = e0.clone()
        e[mask] = x
        out = hand(hand.euler_to_pose(e, torch.zeros(3, dtype=e.dtype)).unsqueeze(0))
        c = cost(out) + 1e-2 * ((x - e0[mask]) ** 2).sum()
        opt.zero_grad()
        c.backward()
        opt.step()
        with torch.no_grad():
            x.clamp_(lo[mask], hi[mask])
    e = e0.clone()
    e[mask] = x.detach()
    return e


def _gaps(hand, e, name):
    pose = hand.euler_to_pose(e, torch.zeros(3, dtype=e.dtype)).unsqueeze(0)
    v = hand(pose, with_vertices=True).vertices[0].detach().numpy()
    return [part_gap(hand, v, a, b) for a, b in POSE_CONTACTS[name]], v


def search(name: str, steps: int) -> dict:
    hand = OpenHand(dtype=torch.float64)
    lo, hi = hand.limits[..., 0].clone(), hand.limits[..., 1].clone()
    mask = torch.zeros(15, 3, dtype=torch.bool)
    mask[12:15] = True  # the thumb
    if name == "pinch":
        e = _start("pinch", {1: (0, 0, 35), 2: (0, 0, 40), 3: (0, 0, 20), **_PINCH_START})
        r = [0.86 * 0.0094, 0.86 * 0.0075]  # thumb, index pad half-thicknesses
    elif name == "lateral":
        e = _start("fist", {1: (0, 0, 60), 2: (0, 0, 75), 3: (0, 0, 45)})
        r = [0.86 * 0.0094, 0.0085]
    elif name == "tripod":
        flex = {1: 40, 2: 40, 3: 20, 4: 40, 5: 45, 6: 20, 10: 50, 11: 60, 12: 35, 7: 55, 8: 65, 9: 35}
        e = _start("pinch", {**{k: (0, 0, f) for k, f in flex.items()}, **_PINCH_START})
        for j in (0, 3):  # index, middle MCP abduction and flexion
            mask[j, 1:] = True
        for j in (1, 2, 4, 5):  # their PIP, DIP flexion
            mask[j, 2] = True
        lo[[0, 3], 1] = -6 * D
        hi[[0, 3], 1] = 6 * D
        r = [0.0155, 0.0155]  # thumb-index, thumb-middle axis distances at contact
    else:
        raise SystemExit(f"unknown pose {name!r}")
    rounds = []
    start = e.clone()
    for _ in range(4 if name == "tripod" else 3):
        if name == "pinch":

            def cost(out, r=tuple(r)):
                pt, nt = _point(out, "thumb", "distal", 0.6, 1, r[0])
                pi, ni = _point(out, "index", "distal", 0.55, 1, r[1])
                return ((pt - pi) ** 2).sum() / 1e-6 + 5 * (1 + nt @ ni) ** 2

        elif name == "lateral":

            def cost(out, r=tuple(r)):
                pt, nt = _point(out, "thumb", "distal", 0.6, 1, r[0])
                pi, ni = _point(out, "index", "middle", 0.55, 2, r[1])
                return ((pt - pi) ** 2).sum() / 1e-6 + 5 * (1 + nt @ ni) ** 2

        else:

            def cost(out, r=tuple(r)):
                ct, yt = _point(out, "thumb", "distal", 0.6)
                ci, yi = _point(out, "index", "distal", 0.6)
                cm, ym = _point(out, "middle", "distal", 0.6)
                mid = 0.5 * (ci + cm)
                u = (mid - ct) / (mid - ct).norm()
                c = (((ct - ci).norm() - r[0]) ** 2 + ((ct - cm).norm() - r[1]) ** 2) / 1e-6
                c = c + torch.relu(0.0155 - (ci - cm).norm()) ** 2 / 1e-6
                c = c + 2 * (1 - yt @ u) ** 2 + torch.relu(0.7 + yi @ u) ** 2 + torch.relu(0.7 + ym @ u) ** 2
                k = out.keypoints[0]
                for a, b in ((6, 7), (10, 11)):  # thumb tip clear of both middle phalanges
                    ab = k[b] - k[a]
                    t = ((ct - k[a]) @ ab / (ab @ ab)).clamp(0, 1)
                    c = c + torch.relu(0.019 - (ct - (k[a] + t * ab)).norm()) ** 2 / 1e-6
                return c

        # pinch, lateral: every round from the start pose; tripod: from the last round's end.
        e = _solve(hand, e if name == "tripod" else start, mask, lo, hi, cost, steps)
        gaps, v = _gaps(hand, e, name)
        rounds.append([round(g * 1e3, 2) for g in gaps])
        if name == "tripod":
            r = [r[0] - (gaps[0] - 3e-4), r[1] - (gaps[1] - 3e-4)]
        elif name == "pinch":  # both pad offsets share the excess
            excess = min(gaps) - 3e-4
            r = [r[0] - excess / 2, r[1] - excess / 2]
        else:  # lateral: the index side's offset takes it
            r = [r[0], r[1] - (gaps[0] - 3e-4)]
    depth, pair = interfinger_depth(hand, v, skip=POSE_CONTACTS[name])
    angles = {k + 1: [round(math.degrees(a), 1) for a in e[k].tolist()] for k in range(15) if mask[k].any()}
    return {
        "pose": name,
        "free_joint_angles_deg": angles,
        "gaps_mm_by_round": rounds,
        "interfinger_depth_mm": round(depth * 1e3, 2),
        "interfinger_pair": pair,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pose", default="pinch", choices=sorted(POSE_CONTACTS))
    ap.add_argument("--steps", type=int, default=600)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(json.dumps(with_versions(search(args.pose, args.steps)), indent=1))


if __name__ == "__main__":
    main()
