"""Named hand poses on the skin: contacts, self-intersection, limits. Prints one JSON object.

    python bench/hand_poses.py [--shapes N] [--seed S]

For every named pose (:mod:`gshoi.hand.poses`) on the default OpenHand:

* ``limit_violation_deg``: the largest Euler angle outside the joint limits (0 = in limits);
* ``contacts_mm``: the signed skin gap of each intended contact (:data:`POSE_CONTACTS`,
  :func:`part_gap`; negative = interpenetration);
* ``interfinger_depth_mm`` / ``interfinger_pair``: the deepest overlap of segments of different
  fingers, intended contacts left out (:func:`interfinger_depth`);
* ``buried_fraction``: the share of skin vertices inside the skin (:func:`gshoi.mesh.buried_fraction`,
  what tests/core/hand/test_hand_mesh.py bounds; it counts fingertips pressed into the palm).

``shapes``: the contact poses on ``--shapes`` random OpenHand shapes (log scale and log bone
factors ~ N(0, 0.05²)), as is and after :func:`gshoi.hand.poses.close_contacts`.
``cmc_axes``: where the thumb metacarpal points (radial and palmar abduction from the index
metacarpal, deg) when one CMC Euler angle moves, which is how the limits were mapped
(gshoi/hand/topology.py).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from gshoi.hand import OpenHand
from gshoi.hand.poses import (
    NAMED_POSES,
    POSE_CONTACTS,
    close_contacts,
    interfinger_depth,
    named_euler,
    part_gap,
)
from gshoi.mesh import buried_fraction
from gshoi.versions import with_versions


def metacarpal_angles(hand: OpenHand, cmc_deg) -> dict[str, float]:
    """Radial and palmar abduction (deg) of the thumb metacarpal from the index metacarpal."""
    euler = torch.zeros(15, 3)
    euler[12] = torch.tensor([math.radians(a) for a in cmc_deg])
    out = hand(hand.euler_to_pose(euler, torch.zeros(3)).unsqueeze(0))
    d = out.frames[0, 13, :3, 0].double().numpy()
    kp = hand.rest_keypoints().double().numpy()
    ref = kp[5] - kp[0]
    ref[1] = 0.0
    ref /= np.linalg.norm(ref)
    p = d.copy()
    p[1] = 0.0
    p /= np.linalg.norm(p)
    radial = math.degrees(math.atan2(-np.cross(ref, p)[1], float(ref @ p)))
    return {"radial": round(radial, 1), "palmar": round(math.degrees(math.asin(d[1])), 1)}


def measure(hand: OpenHand, euler: torch.Tensor, name: str, shape: torch.Tensor | None = None) -> dict:
    """Skin metrics of one pose (euler [15, 3] rad)."""
    pose = hand.euler_to_pose(euler, torch.zeros(3)).unsqueeze(0)
    v = hand(pose, shape=None if shape is None else shape[None], with_vertices=True).vertices[0].numpy()
    contacts = POSE_CONTACTS.get(name, ())
    depth, pair = interfinger_depth(hand, v, skip=contacts)
    lim = hand.limits
    over = torch.maximum(lim[..., 0] - euler, euler - lim[..., 1]).clamp(min=0).max()
    return {
        "limit_violation_deg": round(math.degrees(float(over)), 3),
        "contacts_mm": {f"{a}/{b}": round(part_gap(hand, v, a, b) * 1e3, 2) for a, b in contacts},
        "interfinger_depth_mm": round(depth * 1e3, 2),
        "interfinger_pair": pair,
        "buried_fraction": round(buried_fraction(v, hand.faces)[0], 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    hand = OpenHand()
    res: dict = {"poses": {n: measure(hand, named_euler(n), n) for n in NAMED_POSES}}
    g = torch.Generator().manual_seed(args.seed)
    res["shapes"] = []
    for _ in range(args.shapes):
        shape = 0.05 * torch.randn(hand.shape_dim, generator=g)
        row = {"shape_norm": round(float(shape.norm()), 3)}
        for n in POSE_CONTACTS:
            e = named_euler(n)
            row[n] = measure(hand, e, n, shape)["contacts_mm"]
            row[n + "_closed"] = measure(hand, close_contacts(hand, n, shape), n, shape)["contacts_mm"]
        res["shapes"].append(row)
    axes = {"rest": metacarpal_angles(hand, (0, 0, 0))}
    for i, axis in enumerate(("twist", "abduction", "flexion")):
        for a in (-20, 20):
            cmc = [0.0, 0.0, 0.0]
            cmc[i] = a
            axes[f"{axis}{a:+d}"] = metacarpal_angles(hand, cmc)
    lim = np.degrees(hand.limits[12].double().numpy())
    for ia in (0, 1):
        for jf in (0, 1):
            axes[f"corner_abd{lim[1, ia]:+.0f}_flex{lim[2, jf]:+.0f}"] = metacarpal_angles(
                hand, (0, lim[1, ia], lim[2, jf])
            )
    res["cmc_axes"] = axes
    print(json.dumps(with_versions(res), indent=1))


if __name__ == "__main__":
    main()
