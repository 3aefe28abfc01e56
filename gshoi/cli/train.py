"""``gshoi train``: train the diffusion denoiser on a dataset.

By default (``--noise paper,tracker``) the network is conditional: it is trained on pairs of
(noisy, clean) windows, every train track corrupted ``--corruptions`` times with the dataset's
own noise models and its features built from the noisy joints as at inference
(:mod:`gshoi.reprs.pairs`, issue 15). A fraction of the train objects (``--val-fraction``, unless
the dataset has a val split) is held out for validation, which runs the denoiser and keeps the
best checkpoint in ``OUT/best``; ``--patience`` validations without gain end training early.

``--noise none`` trains the paper's unconditional prior on clean windows (the first shipped
models; the ablation). Its data come from the representation caches
(``gshoi.reprs.cache.build_cache``: built on first use, stored under ``<data>/cache/``) of the
"train" and "val" splits, or from prebuilt cache files (``--train-cache``/``--val-cache``:
safetensors with an "x" tensor [N, F, 21, A, C]).
Run it under ``torchrun --nproc_per_node=N`` for DDP; ``python -m gshoi.cli train ...``
is the same command.

``--max-seconds S`` (or SIGTERM) stops training after the step during which S seconds have
passed (counted from the start of the command, cache building included): that step is
checkpointed, the summary (``"stopped": true``) is written, and the command exits 3; rerunning
it resumes bit-identically.
"""

from __future__ import annotations

import argparse
import json
import logging
import shlex
import sys
from pathlib import Path

from gshoi.errors import GshoiError, ShapeError

__all__ = ["add_train_args", "cmd_train", "register"]

log = logging.getLogger(__name__)


def add_train_args(p: argparse.ArgumentParser) -> None:
    from gshoi.diffusion.config import ModelConfig, TrainConfig

    m, t = ModelConfig(), TrainConfig()
    p.add_argument("--data", help="dataset directory (gshoi dataset make)")
    p.add_argument("--out", required=True, help="checkpoint directory (written and resumed)")
    p.add_argument("--repr", default="j2gs", choices=("j2gs", "anchor"), help="representation")
    p.add_argument("--train-cache", help="instead of --data: a safetensors file with 'x' [N,F,21,A,C]")
    p.add_argument("--val-cache", help="validation cache file for --train-cache")
    p.add_argument("--window", type=int, default=10, help="frames per training window")
    p.add_argument("--stride", type=int, default=5, help="frame stride between windows")
    p.add_argument("--draws", type=int, default=2, help="--noise none: random anchor draws per window")
    p.add_argument("--noise", default="paper,tracker",
                   help="noise models to train on (comma-separated, from the dataset's manifest), or "
                        "'none' for the unconditional prior on clean windows")  # fmt: skip
    p.add_argument("--corruptions", type=int, default=8, help="noisy copies of every train track")
    p.add_argument("--val-fraction", type=float, default=0.2,
                   help="share of the train objects held out for validation (no val split)")  # fmt: skip
    p.add_argument("--prefit", action="store_true",
                   help="train on the pose fit of each noisy track (the denoiser fits first)")  # fmt: skip
    p.add_argument("--train-fraction", type=float, default=1.0,
                   help="share of the training sequences to use (learning curves)")  # fmt: skip
    p.add_argument("--patience", type=int, default=6,
                   help="validations without gain before stopping early (0: never)")  # fmt: skip
    p.add_argument("--val-t0", type=int, default=t.val_t0,
                   help="t0 of the denoiser run by validation (and the checkpoint's default)")  # fmt: skip
    p.add_argument("--val-steps", type=int, default=t.val_steps,
                   help="DDIM steps of the denoiser validation runs (the checkpoint's default)")  # fmt: skip
    p.add_argument("--causal", action="store_true",
                   help="each frame sees only itself and earlier ones (live use, gshoi.online)")  # fmt: skip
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
    p.add_argument("--init", metavar="CKPT",
                   help="fine-tune: start from this checkpoint's weights (a directory or shipped:NAME; "
                        "same network sizes), with a fresh optimiser and schedule")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--summary-json", help="write the training summary here ('{rank}' is replaced)")
    p.add_argument("--max-seconds", type=float, default=None,
                   help="stop cleanly after the step at which this many seconds have passed (also on "
                        "SIGTERM): checkpoint, exit 3, resumable by rerunning the same command")  # fmt: skip


def register(subparsers) -> None:
    """Add ``gshoi train`` to the main CLI."""
    p = subparsers.add_parser("train", help="train the diffusion denoiser on a dataset")
    add_train_args(p)
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    from gshoi.deadline import Deadline

    return _train(args, Deadline(args.max_seconds))


def _train(args: argparse.Namespace, deadline) -> int:
    from gshoi.deadline import stop_on_signals
    from gshoi.diffusion.model import ModelConfig
    from gshoi.diffusion.train import TrainConfig, train_diffusion
    from gshoi.errors import Stopped
    from gshoi.io import atomic_write
    from gshoi.reprs.cache import load_training_data
    from gshoi.reprs.pairs import load_pair_data

    init = str(_init_dir(args.init)) if args.init else None  # before the (slow) data: fail fast
    noise = () if args.noise.strip().lower() == "none" else tuple(k.strip() for k in args.noise.split(","))
    if noise and args.train_cache:
        raise GshoiError("--train-cache holds clean windows: use it with --noise none")
    if noise:
        if not args.data:
            raise GshoiError("training on noisy/clean pairs needs --data DIR (a gshoi dataset)")
        train_x, val_x, rc = load_pair_data(
            args.data, args.repr, noise=noise, corruptions=args.corruptions, window=args.window,
            stride=args.stride, seed=args.seed, val_fraction=args.val_fraction,
            train_fraction=args.train_fraction, prefit=_prefit() if args.prefit else None,
            progress=not args.no_progress,
        )  # fmt: skip
    else:
        train_x, val_x, rc = load_training_data(
            data=args.data, train_cache=args.train_cache, val_cache=args.val_cache, repr_name=args.repr,
            window=args.window, stride=args.stride, draws=args.draws, seed=args.seed,
            progress=not args.no_progress,
        )  # fmt: skip
    x = train_x["cond"] if isinstance(train_x, dict) else train_x
    if x.dim() != 5:
        raise ShapeError(f"training data must be [N, F, 21, A, C], got {tuple(x.shape)}")
    try:
        mc = ModelConfig(
            frames=int(x.shape[1]),
            joints=21,
            anchors=int(x.shape[3]),
            channels=int(x.shape[4]),
            conditional=bool(noise),
            causal=bool(args.causal),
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
        patience=args.patience if noise else 0, val_t0=args.val_t0, val_steps=args.val_steps,
        init=init,
    )  # fmt: skip
    if args.device not in (None, "cpu", "cuda") and not str(args.device).startswith("cuda:"):
        raise GshoiError(f"--device must be cpu or cuda, got {args.device!r}")
    if args.device and args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise GshoiError("--device cuda was asked for but torch sees no CUDA device; use --device cpu")

    def write_summary(summary: dict) -> None:
        if args.summary_json:
            path = Path(args.summary_json.replace("{rank}", str(summary["rank"])))
            atomic_write(path, json.dumps(summary, indent=1))

    # SIGTERM stops training cleanly after a step (checkpointed, resumable); while the data is
    # still being built it kills the process as usual (nothing is lost: the caches are atomic).
    try:
        with stop_on_signals(deadline):
            summary = train_diffusion(
                train_x, val_x, tc, args.out, model_cfg=mc, repr_config=rc, diffusion_cfg={"T": args.T},
                resume=not args.no_resume, device=args.device, progress=not args.no_progress,
                command="gshoi " + shlex.join(sys.argv[1:]) if sys.argv else None, deadline=deadline,
            )  # fmt: skip
    except Stopped as exc:
        write_summary(exc.result or {"rank": 0, "stopped": True})
        raise
    write_summary(summary)
    if summary["rank"] == 0:
        val = summary["val_loss"]
        print(
            f"trained to step {summary['step']} in {summary['wall_time_s']:.1f} s "
            f"(loss {summary['final_loss']}, val {val}); checkpoint: {args.out}"
        )
    return 0


def _init_dir(text: str) -> Path:
    from gshoi.denoiser import resolve_checkpoint

    path = resolve_checkpoint(text)
    if not (path / "config.json").is_file() or not (path / "model.safetensors").is_file():
        raise GshoiError(
            f"--init {text}: {path} is not a checkpoint directory (config.json, model.safetensors)"
        )
    return path


def _prefit() -> dict:
    """The pre-fit settings: the denoiser's default pose-fit smoothness and iterations."""
    from gshoi.denoiser_config import DenoiseConfig

    d = DenoiseConfig()
    from gshoi.denoiser_config import DEFAULT_SMOOTH

    return {**DEFAULT_SMOOTH, "order": d.smooth_order, "iterations": d.fit_iterations}
