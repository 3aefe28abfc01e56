"""``gshoi hand demo|info|render``: inspect and render hand models (argument parsing and output)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEMO_POSES = ("open", "fist", "pinch", "grasp")


def _hand_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="openhand", help="'openhand' (built-in) or a MANO .pkl path")
    p.add_argument("--side", choices=("right", "left"), default="right")


def _csv(text: str) -> list[str]:
    return [t for t in (s.strip() for s in text.split(",")) if t]


def _cmd_hand_info(args: argparse.Namespace) -> int:
    from gshoi.hand.info import hand_info

    info = hand_info(args.model, args.side)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['model']} ({info['side']} hand): {info['vertices']} vertices, {info['faces']} faces")
    print("\nfinger      phalanges (mm)   published mean (mm)")
    for f, d in info["finger_lengths"].items():
        print(f"{f:<10} {d['phalanges_mm']:>10.1f} {d['published_mean_mm']:>18.1f}")
    print("\nbone                       length (mm)")
    for name, L in info["bone_lengths_mm"].items():
        print(f"{name:<26} {L:>8.1f}")
    print("\njoint          twist (deg)    abduction (deg)  flexion (deg)")
    for j, lim in info["joint_limits_deg"].items():
        cells = "  ".join(f"[{lo:>6.1f},{hi:>6.1f}]" for lo, hi in lim.values())
        print(f"{j:<12} {cells}")
    return 0


def _cmd_hand_render(args: argparse.Namespace) -> int:
    from gshoi.hand import load_hand
    from gshoi.hand.render import render_named_poses

    hand = load_hand(args.model, args.side)
    paths = render_named_poses(hand, _csv(args.poses), args.out, views=_csv(args.views), size=args.size)
    for p in paths:
        print(p)
    return 0


def _cmd_hand_demo(args: argparse.Namespace) -> int:
    """Build the hand, pose it, render it, print its numbers."""
    import torch

    from gshoi.hand import load_hand, named_pose
    from gshoi.hand.render import render_named_poses
    from gshoi.hand.topology import KEYPOINT_NAMES

    hand = load_hand(args.model, args.side)
    print(f"built {hand!r}")
    from gshoi.hand.info import hand_info

    info = hand_info(args.model, args.side)
    print("\nbone lengths (mm):")
    for name, L in info["bone_lengths_mm"].items():
        print(f"  {name:<26} {L:7.1f}")
    print("finger totals (sum of phalanges, mm) vs published adult mean:")
    for f, d in info["finger_lengths"].items():
        print(f"  {f:<8} {d['phalanges_mm']:7.1f}   ({d['published_mean_mm']:.1f})")
    out = Path(args.out)
    record = {}
    for name in DEMO_POSES:
        kp = hand.forward(named_pose(hand, name).unsqueeze(0)).keypoints[0] * 1e3
        record[name] = {n: [round(v, 2) for v in p] for n, p in zip(KEYPOINT_NAMES, kp.tolist(), strict=True)}
        print(f"\nkeypoints of '{name}' (mm, canonical frame: x fingers, y palm normal, z thumb):")
        for n, p in record[name].items():
            print(f"  {n:<11} {p[0]:8.1f} {p[1]:8.1f} {p[2]:8.1f}")
    out.mkdir(parents=True, exist_ok=True)
    from gshoi.io import atomic_write

    atomic_write(out / "keypoints_mm.json", json.dumps(record, indent=1))
    with torch.no_grad():
        paths = render_named_poses(hand, DEMO_POSES, out, size=args.size)
    print(f"\nwrote {len(paths)} PNGs and keypoints_mm.json to {out}/ (contact sheet: {paths[-1]})")
    return 0


def register(sub) -> None:
    hand = sub.add_parser("hand", help="inspect and render hand models")
    hsub = hand.add_subparsers(dest="hand_command", required=True)
    hdemo = hsub.add_parser("demo", help="build the built-in hand, pose it, render PNGs")
    hdemo.add_argument("--out", default="out/hand_demo", help="output directory")
    hdemo.add_argument("--size", type=int, default=384, help="image size in pixels")
    _hand_args(hdemo)
    hdemo.set_defaults(func=_cmd_hand_demo)
    info = hsub.add_parser("info", help="bone lengths, keypoint names, joint limits")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    _hand_args(info)
    info.set_defaults(func=_cmd_hand_info)
    render = hsub.add_parser("render", help="render named poses to PNG files")
    render.add_argument("--out", required=True, help="output directory")
    render.add_argument("--poses", default="open,fist,pinch,grasp,point", help="comma-separated names")
    render.add_argument(
        "--views",
        default="palm,side,three_quarter",
        help="palm, back, side, pinky_side, three_quarter",
    )
    render.add_argument("--size", type=int, default=384)
    _hand_args(render)
    render.set_defaults(func=_cmd_hand_render)
