"""``gshoi train``: train the diffusion denoiser on a dataset's clean representations.

Data come from the representation caches (``gshoi.reprs.cache.build_cache``: built on first use,
stored under ``<data>/cache/``) of the "train" and "val" splits, or from prebuilt cache files
(``--train-cache``/``--val-cache``: safetensors with an "x" tensor [N, F, 21, A, C]).
Run it under ``torchrun --nproc_per_node=N`` for DDP; ``python -m gshoi.diffusion.cli train ...``
works without the main ``gshoi`` command.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from gshoi.errors import FileFormatError, GshoiError, MissingFileError, ShapeError

__all__ = ["add_train_args", "cmd_train", "load_cache_file", "main", "register"]

log = logging.getLogger(__name__)


def add_train_args(p: argparse.ArgumentParser) -> None:
    from .model import ModelConfig
    from .train import TrainConfig

    m, t = ModelConfig(), TrainConfig()
    p.add_argument("--data", help="dataset directory (gshoi dataset make)")
    p.add_argument("--out", required=True, help="checkpoint directory (written and resumed)")
    p.add_argument("--repr", default="j2gs", choices=("j2gs", "anchor"), help="representation")
    p.add_argument("--train-cache", help="instead of --data: a safetensors file with 'x' [N,F,21,A,C]")
    p.add_argument("--val-cache", help="validation cache file for --train-cache")
    p.add_argument("--window", type=int, default=10, help="frames per training window")
    p.add_argument("--stride", type=int, default=5, help="frame stride between windows")
    p.add_argument("--draws", type=int, default=2, help="random anchor draws per window (augmentation)")
    p.add_argument("--steps", type=int, default=t.steps)
    p.add_argument("--batch", type=int, default=t.batch, help="global batch (split across DDP ranks)")
    p.add_argument("--lr", type=float, default=t.lr)
    p.add_argument("--weight-decay", type=float, default=t.weight_decay)
    p.add_argument("--warmup", type=int, default=t.warmup)
    p.add_argument("--lr-schedule", choices=("cosine", "constant"), default=t.schedule)
    p.add_argument("--grad-clip", type=float, default=t.grad_clip)
    p.add_argument("--ema-decay", type=float, default=t.ema_decay)
    p.add_argument("--seed", type=int, default=t.seed)
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads per process")
    p.add_argument("--width", type=int, default=m.width)
    p.add_argument("--layers", type=int, default=m.layers)
    p.add_argument("--heads", type=int, default=m.heads)
    p.add_argument("--ff", type=int, default=m.ff)
    p.add_argument("--anchor-width", type=int, default=m.anchor_width)
    p.add_argument("--dropout", type=float, default=m.dropout)
    p.add_argument("--T", type=int, default=1000, dest="T", help="diffusion steps")
    p.add_argument("--val-every", type=int, default=t.val_every)
    p.add_argument("--val-windows", type=int, default=t.val_windows)
    p.add_argument("--ckpt-every", type=int, default=t.ckpt_every)
    p.add_argument("--log-every", type=int, default=t.log_every)
    p.add_argument("--no-resume", action="store_true", help="start over even if --out holds a checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--summary-json", help="write the training summary here ('{rank}' is replaced)")


def register(subparsers) -> None:
    """Add ``gshoi train`` to the main CLI."""
    p = subparsers.add_parser("train", help="train the diffusion denoiser on a dataset")
    add_train_args(p)
    p.set_defaults(func=cmd_train)


def load_cache_file(path: str | Path):
    """'x' [N, F, 21, A, C] float32 from a safetensors cache file."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"cache file {path} does not exist")
    try:
        data = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a readable safetensors file ({exc})") from exc
    if "x" not in data:
        raise FileFormatError(f"{path}: no tensor 'x' (found {sorted(data)})")
    return data["x"].float()


def _load_data(args):
    """(train_x, val_x | None, repr_config dict)."""
    if args.train_cache:
        train_x = load_cache_file(args.train_cache)
        val_x = load_cache_file(args.val_cache) if args.val_cache else None
        rc = {"name": args.repr, "config": {}, "source": {"train_cache": str(args.train_cache)}}
        return train_x, val_x, rc
    if not args.data:
        raise GshoiError("gshoi train needs --data DIR (a gshoi dataset) or --train-cache FILE")
    from gshoi.data.dataset import Dataset

    ds = Dataset.open(args.data)
    try:
        from gshoi.reprs import get_representation
        from gshoi.reprs.cache import build_cache
    except ImportError as exc:
        raise GshoiError(f"the representation package gshoi.reprs is not available ({exc})") from exc
    rep = get_representation(args.repr)
    kw = {"window": args.window, "stride": args.stride, "draws": args.draws, "seed": args.seed}
    progress = not args.no_progress
    train_x = build_cache(args.data, "train", rep, progress=progress, **kw)["x"]
    val_x = None
    if ds.sequences("val"):
        val_x = build_cache(args.data, "val", rep, progress=progress, **kw)["x"]
    else:
        log.warning("%s has no 'val' sequences: training without a validation loss", args.data)
    rc = {"name": rep.name, "config": dict(rep.config), "cache": kw}
    return train_x.float(), (val_x.float() if val_x is not None else None), rc


def cmd_train(args: argparse.Namespace) -> int:
    from .model import ModelConfig
    from .train import TrainConfig, train_diffusion

    train_x, val_x, rc = _load_data(args)
    if train_x.dim() != 5:
        raise ShapeError(f"training data must be [N, F, 21, A, C], got {tuple(train_x.shape)}")
    try:
        mc = ModelConfig(
            frames=int(train_x.shape[1]),
            joints=21,
            anchors=int(train_x.shape[3]),
            channels=int(train_x.shape[4]),
            width=args.width,
            layers=args.layers,
            heads=args.heads,
            ff=args.ff,
            dropout=args.dropout,
            anchor_width=args.anchor_width,
        )
    except ValueError as exc:
        raise GshoiError(f"invalid network size: {exc}") from exc
    tc = TrainConfig(
        steps=args.steps, batch=args.batch, lr=args.lr, weight_decay=args.weight_decay, warmup=args.warmup,
        schedule=args.lr_schedule, grad_clip=args.grad_clip, ema_decay=args.ema_decay,
        val_every=args.val_every, val_windows=args.val_windows, ckpt_every=args.ckpt_every,
        log_every=args.log_every, seed=args.seed, threads=args.threads,
    )  # fmt: skip
    if args.device not in (None, "cpu", "cuda") and not str(args.device).startswith("cuda:"):
        raise GshoiError(f"--device must be cpu or cuda, got {args.device!r}")
    if args.device and args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise GshoiError("--device cuda was asked for but torch sees no CUDA device; use --device cpu")
    summary = train_diffusion(
        train_x, val_x, tc, args.out, model_cfg=mc, repr_config=rc, diffusion_cfg={"T": args.T},
        resume=not args.no_resume, device=args.device, progress=not args.no_progress,
        command="gshoi " + shlex.join(sys.argv[1:]) if sys.argv else None,
    )  # fmt: skip
    if args.summary_json:
        path = Path(args.summary_json.replace("{rank}", str(summary["rank"])))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=1))
    if summary["rank"] == 0:
        val = summary["val_loss"]
        print(
            f"trained to step {summary['step']} in {summary['wall_time_s']:.1f} s "
            f"(loss {summary['final_loss']}, val {val}); checkpoint: {args.out}"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry: ``python -m gshoi.diffusion.cli train ...`` (used with torchrun)."""
    parser = argparse.ArgumentParser(prog="gshoi")
    sub = parser.add_subparsers(dest="command", required=True)
    register(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=os.environ.get("GSHOI_LOG", "WARNING"), format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        return int(args.func(args))
    except GshoiError as exc:
        print(f"gshoi: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
