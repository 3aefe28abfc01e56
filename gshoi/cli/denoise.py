"""``gshoi denoise``: one track near one object, or every sequence of a dataset split."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from gshoi.baselines import DEFAULT_SIGMA, METHODS
from gshoi.errors import GshoiError, MissingFileError

log = logging.getLogger(__name__)


def add_denoiser_args(p: argparse.ArgumentParser) -> None:
    """Options shared by ``gshoi denoise`` and ``gshoi demo``."""
    from gshoi.denoiser_config import FIT_SHAPES, FIT_SMOOTHNESS, GDP_METHODS, SAMPLERS, DenoiseConfig

    d = DenoiseConfig()
    p.add_argument("--checkpoint",
                   help="checkpoint dir or shipped:NAME (default: the shipped one for --repr)")  # fmt: skip
    p.add_argument("--repr", default=None, choices=("j2gs", "anchor"), help="representation (default j2gs)")
    p.add_argument("--sampler", default=d.sampler, choices=SAMPLERS, help="ddim (few steps) or ddpm")
    p.add_argument(
        "--steps", type=int, default=d.steps, help="DDIM steps (ignored by ddpm; default: the checkpoint's)"
    )
    p.add_argument(
        "--t0",
        type=int,
        default=d.t0,
        help="diffusion step the noisy input is q-sampled to (default: the checkpoint's)",
    )
    p.add_argument("--seeds", type=int, default=d.seeds, help="average over this many noise draws")
    p.add_argument("--gdp", default=d.gdp, choices=GDP_METHODS, help="geometry-aware de-penetration")
    p.add_argument(
        "--no-push", action="store_true",
        help="skip the hand push after GDP (gshoi.gdp.push: the hand translated out of the object)",
    )  # fmt: skip
    p.add_argument("--close", action="store_true", help="contact closing after GDP (gshoi.gdp.close)")
    p.add_argument(
        "--gain",
        type=float,
        default=None,
        help="scale of the network's correction (default: the checkpoint's)",
    )
    p.add_argument("--no-diffusion", action="store_true", help="skip the diffusion stage (GDP alone)")
    p.add_argument("--refine", type=int, default=d.refine, help="J2GS decode refinements")
    p.add_argument(
        "--fit-smoothness", default=d.fit_smoothness, choices=FIT_SMOOTHNESS,
        help="pose-fit smoothness: per-group metric weights, or the legacy raw-parameter weight",
    )  # fmt: skip
    p.add_argument(
        "--fit-shape", default=d.fit_shape, choices=FIT_SHAPES,
        help="hand shape of the pose fit: the input track's, or measured from the denoised joints",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", default="cpu", help="cpu or cuda")


def make_denoiser(args: argparse.Namespace):
    from gshoi.denoiser import DenoiseConfig, Denoiser

    cfg = DenoiseConfig(
        t0=args.t0,
        sampler=args.sampler,
        steps=args.steps,
        seeds=args.seeds,
        gdp=args.gdp,
        push=not args.no_push,
        close=args.close,
        gain=args.gain,
        seed=args.seed,
        diffusion=not args.no_diffusion,
        refine=args.refine,
        fit_smoothness=args.fit_smoothness,
        fit_shape=args.fit_shape,
    )
    shipped = args.checkpoint is not None and args.checkpoint.startswith("shipped:")
    if args.checkpoint is not None and not shipped and not Path(args.checkpoint).is_dir():
        raise MissingFileError(f"--checkpoint {args.checkpoint}: no such directory")
    return Denoiser(args.checkpoint, repr_name=args.repr, config=cfg, device=args.device)


def make_method(args: argparse.Namespace):
    """The ``--method``: the denoiser, or a baseline (:mod:`gshoi.baselines`) using its pose fit."""
    from gshoi.baselines import Baseline

    den = make_denoiser(args)
    if args.method == "denoiser":
        return den
    return Baseline(args.method, den.fit, sigma=args.sigma, settings=den.describe())


def _cmd_denoise(args: argparse.Namespace) -> int:
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.ply import read_ply

    single = args.input is not None or args.object is not None or args.output is not None
    if single == (args.data is not None):
        raise GshoiError("give either --object/--input/--output (one track) or --data DIR (a dataset split)")
    if args.sigma is not None and args.method != "lowpass":
        raise GshoiError(f"--sigma is the low-pass's width: it needs --method lowpass (got {args.method})")
    args.sigma = DEFAULT_SIGMA if args.sigma is None else args.sigma
    den = make_method(args)
    if single:
        baseline = args.method != "denoiser"  # the baselines do not use the object
        if not (args.input and (args.object or baseline) and args.output):
            need = "--input TRACK.npz and --output OUT.npz" + ("" if baseline else " and --object OBJ.ply")
            raise GshoiError(f"one-track mode needs {need}")
        track = PoseTrack.load(args.input)
        gaussians = read_ply(args.object) if args.object else None
        res = den(track, gaussians)
        out = res.track.save(args.output)
        print(json.dumps({"output": str(out), "method": args.method, "frames": len(track),
                          "timings_s": res.timings, "gdp": res.gdp}, indent=1, default=str))  # fmt: skip
        return 0
    from gshoi.denoiser import denoise_split

    summary = denoise_split(
        den, args.data, args.split, args.name, source=args.source, limit=args.limit,
        diffused_name=args.diffused_name,
    )  # fmt: skip
    print(json.dumps(summary, indent=1, default=str))
    return 0 if not summary["failed"] else 1


def register(sub) -> None:
    p = sub.add_parser("denoise", help="denoise a hand pose track near an object (J2GS + diffusion + GDP)")
    p.add_argument(
        "--method", default="denoiser", choices=METHODS,
        help="denoiser (default), or a baseline: lowpass (Gaussian low-pass of the keypoints over time, "
        "then the denoiser's pose fit) or fit (the pose fit alone); baselines need no --object",
    )  # fmt: skip
    p.add_argument(
        "--sigma",
        type=float,
        default=None,
        help=f"low-pass width in frames (--method lowpass; default {DEFAULT_SIGMA:g})",
    )
    p.add_argument("--object", help="object Gaussians (.ply, 2DGS/3DGS/gsplat)")
    p.add_argument("--input", help="noisy pose track (.npz), in the object's frame")
    p.add_argument("--output", help="where to write the denoised track (.npz)")
    p.add_argument("--data", help="dataset directory: denoise every sequence of --split instead")
    p.add_argument("--split", default="test", help="dataset split (with --data)")
    p.add_argument("--name", default="denoised", help="output track name in the dataset (with --data)")
    p.add_argument("--source", default="noisy", help="input track name in the dataset (with --data)")
    p.add_argument("--limit", type=int, default=None, help="at most this many sequences (with --data)")
    p.add_argument("--diffused-name", help="also save the pose before GDP under this name (with --data)")
    add_denoiser_args(p)
    p.set_defaults(func=_cmd_denoise)
