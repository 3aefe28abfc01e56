"""The ``gshoi`` command. The composition root: heavy or optional layers (sim, hardware)
are imported inside the subcommands that need them.

User errors (:class:`gshoi.errors.GshoiError`) are printed without a traceback and exit 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from gshoi.errors import GshoiError

log = logging.getLogger("gshoi")

DEMO_POSES = ("open", "fist", "pinch", "grasp")

#: Modules that add subcommands: ``register(subparsers)`` and, for device emulators,
#: ``register_emulators(emulate_subparsers)``. Their registration is argparse only; heavy
#: or optional packages are imported inside the handlers.
COMMAND_MODULES = (
    "gshoi.gaussians.object_cli",
    "gshoi.gaussians.render_cli",
    "gshoi.diffusion.cli",
    "gshoi.cli.denoise",
    "gshoi.cli.evaluate",
    "gshoi.data.dataset_cli",
    "sim.cli",
    "hardware.servo.cli",
    "hardware.trackers.cli",
)


def _hand_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default="openhand", help="'openhand' (built-in) or a MANO .pkl path")
    p.add_argument("--side", choices=("right", "left"), default="right")


def _csv(text: str) -> list[str]:
    return [t for t in (s.strip() for s in text.split(",")) if t]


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


def _cmd_hand_info(args: argparse.Namespace) -> int:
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


def _cmd_demo(args: argparse.Namespace) -> int:
    """The README's main job: denoise the bundled sequence, render before/after, report metrics."""
    from gshoi.cli.denoise import make_denoiser
    from gshoi.eval.demo import run_demo

    report = run_demo(
        args.out, denoiser=make_denoiser(args), size=args.size, views=args.views, seed=args.seed
    )
    from gshoi.eval.demo import markdown

    print(markdown(report["metrics"]))
    t = report["timings_s"]
    print(f"\ndenoised {report['demo'].get('sequence', 'the demo sequence')} in {t['total_s']:.1f} s "
          f"(demo total {t['demo_total_s']:.1f} s); wrote {report['files']['png']}, metrics.md and "
          f"report.json to {args.out}/")  # fmt: skip
    return 0


def _cmd_hand_demo(args: argparse.Namespace) -> int:
    """Build the hand, pose it, render it, print its numbers."""
    import torch

    from gshoi.hand import load_hand, named_pose
    from gshoi.hand.render import render_named_poses
    from gshoi.hand.topology import KEYPOINT_NAMES

    hand = load_hand(args.model, args.side)
    print(f"built {hand!r}")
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
    (out / "keypoints_mm.json").write_text(json.dumps(record, indent=1))
    with torch.no_grad():
        paths = render_named_poses(hand, DEMO_POSES, out, size=args.size)
    print(f"\nwrote {len(paths)} PNGs and keypoints_mm.json to {out}/ (contact sheet: {paths[-1]})")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gshoi", description="gshoi: denoise, render and check hand-object grasps."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    from gshoi.versions import version_line

    parser.add_argument("--version", action="version", version=version_line(), help="versions, then exit")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="denoise the bundled noisy grasp; before/after PNG, metrics, JSON")
    demo.add_argument("--out", default="out/demo", help="output directory")
    demo.add_argument("--size", type=int, default=192, help="render size in pixels")
    demo.add_argument("--views", type=int, default=3, help="views per row of before_after.png")
    from gshoi.cli.denoise import add_denoiser_args

    add_denoiser_args(demo)
    demo.set_defaults(func=_cmd_demo)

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

    import importlib

    modules = []
    for name in COMMAND_MODULES:
        try:
            modules.append(importlib.import_module(name))
        except ModuleNotFoundError as exc:
            if exc.name is None or not name.startswith(exc.name):  # a dependency is missing, not the module
                raise
            log.debug("command module %s not present", name)
    for mod in modules:
        if hasattr(mod, "register"):
            mod.register(sub)
    emulating = [m for m in modules if hasattr(m, "register_emulators")]
    if emulating:
        emulate = sub.add_parser("emulate", help="run a device emulator for dry runs and tests")
        esub = emulate.add_subparsers(dest="device", required=True)
        for mod in emulating:
            mod.register_emulators(esub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except GshoiError as exc:
        print(f"gshoi: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `gshoi hand info | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
