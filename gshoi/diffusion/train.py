"""Training loop: AdamW, warmup + cosine/constant LR, clipping, EMA, validation, checkpoints,
resume and DistributedDataParallel (torchrun; gloo on CPU, nccl on CUDA).

Randomness: the batch indices, diffusion steps and noise of step s on rank r come from a
generator seeded with (seed, r, s), so a resumed run draws exactly what an uninterrupted one
would, and ranks draw different batches; torch's global generator (dropout) is reseeded from the
same (seed, rank, step) before each step. Validation uses a fixed t grid and a fixed noise seed.
A run killed at any moment and resumed from its last checkpoint therefore ends with the same
weights, bit for bit, as an uninterrupted one (tests/core/diffusion/test_crash_resume.py).

A ``deadline`` (``gshoi train --max-seconds``, or SIGTERM) stops training after the current step:
a checkpoint of that step is written and :class:`~gshoi.errors.Stopped` raised; rerunning resumes.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import logging
import math
import os
import shlex
import sys
import time
from pathlib import Path

import torch
from torch import Tensor, nn

from gshoi.deadline import Deadline
from gshoi.diffusion.config import TrainConfig
from gshoi.errors import GshoiError, ShapeError, Stopped
from gshoi.io import atomic_write, remove_stale_temps
from gshoi.versions import installed_versions

from .checkpoint import load_checkpoint, load_train_state, read_config, read_train_state, save_checkpoint
from .model import DenoiserNet, ModelConfig
from .schedule import GaussianDiffusion

__all__ = ["TrainConfig", "channel_stats", "lr_at", "param_hash", "train_diffusion", "validation_loss"]

log = logging.getLogger(__name__)


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Learning rate of (0-based) step: linear warmup, then cosine to min_lr_ratio·lr or constant."""
    warm = min(1.0, (step + 1) / max(cfg.warmup, 1))
    if cfg.schedule == "constant":
        return cfg.lr * warm
    span = max(cfg.steps - cfg.warmup, 1)
    p = min(max(step - cfg.warmup, 0) / span, 1.0)
    return cfg.lr * warm * (cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * p)))


def _step_seed(seed: int, rank: int, step: int) -> int:
    return (seed * 1_000_003 + rank * 7_919 + step * 104_729) % (2**63)


def _step_generator(seed: int, rank: int, step: int) -> torch.Generator:
    return torch.Generator().manual_seed(_step_seed(seed, rank, step))


def channel_stats(x: Tensor, chunk: int = 4096) -> tuple[Tensor, Tensor]:
    """Per-channel mean and std [C] of x [N, ..., C], accumulated in float64 chunks."""
    C = x.shape[-1]
    s = torch.zeros(C, dtype=torch.float64)
    s2 = torch.zeros(C, dtype=torch.float64)
    n = 0
    for i in range(0, x.shape[0], chunk):
        v = x[i : i + chunk].reshape(-1, C).double().cpu()
        s += v.sum(0)
        s2 += (v * v).sum(0)
        n += v.shape[0]
    mean = s / n
    std = (s2 / n - mean * mean).clamp_min(0).sqrt()
    return mean.float(), std.float()


def param_hash(model: nn.Module) -> str:
    """SHA-256 of a model's parameters and buffers (names, shapes, bytes): equal iff identical."""
    h = hashlib.sha256()
    for k, v in sorted(getattr(model, "module", model).state_dict().items()):
        h.update(k.encode())
        h.update(str(tuple(v.shape)).encode())
        h.update(v.detach().to("cpu").contiguous().numpy().tobytes())
    return h.hexdigest()


Data = Tensor | dict[str, Tensor]


def _rows(data: Data, idx: Tensor, device) -> dict[str, Tensor]:
    """Rows ``idx`` of a training set (a tensor of clean windows, or pairs) as a batch dict."""
    if isinstance(data, Tensor):
        return {"x": data[idx].to(device, non_blocking=True)}
    return {k: data[k][idx].to(device, non_blocking=True) for k in ("x", "cond") if k in data}


def _count(data: Data) -> int:
    return int((data if isinstance(data, Tensor) else data["x"]).shape[0])


@torch.no_grad()
def validation_loss(
    model: nn.Module,
    diffusion: GaussianDiffusion,
    val_x: Data,
    cfg: TrainConfig,
    device,
    joint_scale: float | None = None,
) -> dict:
    """Mean loss on up to ``val_windows`` evenly spaced windows × a fixed grid of t, fixed noise.

    For pairs (a conditional model) it also runs the denoiser as inference does (DDIM
    ``val_steps`` steps from ``val_t0``) and reports the decoded joints' mean error in mm
    (``val_mpjpe_mm``; ``joint_scale`` is the representation's length unit in metres) beside the
    input's own (``val_input_mm``).
    """
    n = _count(val_x)
    idx = torch.linspace(0, n - 1, min(n, cfg.val_windows)).round().long().unique()
    ts = torch.linspace(0, diffusion.T - 1, cfg.val_timesteps).round().long()
    g = torch.Generator().manual_seed(cfg.val_seed)
    was = model.training
    model.eval()
    per_t = torch.zeros(len(ts), dtype=torch.float64)
    count = 0
    bs = max(cfg.batch, 16) * 2
    err_sum, in_sum, cells = 0.0, 0.0, 0
    for i in range(0, len(idx), bs):
        b = _rows(val_x, idx[i : i + bs], device)
        xb = b["x"]
        for j, t in enumerate(ts.tolist()):
            tv = torch.full((xb.shape[0],), t, dtype=torch.long, device=xb.device)
            noise = torch.randn(xb.shape, generator=g).to(xb)
            per_t[j] += float(
                diffusion.loss(model, xb, t=tv, noise=noise, reduce=False, cond=b.get("cond")).double().sum()
            )  # fmt: skip
        count += xb.shape[0]
        if "cond" in b:
            delta = diffusion.denoise(model, b["cond"], t0=cfg.val_t0, steps=cfg.val_steps, generator=g)
            err_sum += float((delta - xb).norm(dim=-1).sum()) * 1e3
            in_sum += float(xb.norm(dim=-1).sum()) * 1e3
            cells += xb[..., 0].numel()
    model.train(was)
    per_t /= max(count, 1)
    res = {
        "val_loss": float(per_t.mean()),
        "val_loss_by_t": dict(zip(map(str, ts.tolist()), per_t.tolist(), strict=True)),
    }
    if cells:
        res["val_mpjpe_mm"] = err_sum / cells
        res["val_input_mm"] = in_sum / cells
    return res


def _check_data(x: Data, name: str, mc: ModelConfig) -> None:
    if isinstance(x, dict):
        if mc.conditional != ("cond" in x):
            what = (
                "a conditional network needs pairs (x, cond)"
                if mc.conditional
                else "pairs need a conditional network"
            )
            raise GshoiError(f"{name}: {what}")
        _check_windows(x["cond"], f"{name}['cond']", mc)
        r = x["x"]
        if not isinstance(r, Tensor) or tuple(r.shape) != (*x["cond"].shape[:3], 3):
            raise ShapeError(f"{name}['x'] must hold the joint corrections [N, F, 21, 3] of cond "
                             f"{tuple(x['cond'].shape)}, got {tuple(getattr(r, 'shape', ()))}")  # fmt: skip
        if not torch.isfinite(r).all():
            raise GshoiError(f"{name}['x'] contains NaN or inf values")
        return
    if mc.conditional:
        raise GshoiError(
            f"{name}: a conditional network is trained on pairs (gshoi.reprs.pairs), not clean windows"
        )
    _check_windows(x, name, mc)


def _check_windows(x: Tensor, name: str, mc: ModelConfig) -> None:
    if not isinstance(x, Tensor) or x.dim() != 5:
        raise ShapeError(f"{name} must be a tensor [N, F, 21, A, C], got {getattr(x, 'shape', type(x))}")
    if x.shape[0] < 1:
        raise GshoiError(f"{name} is empty: no training windows (check the dataset split)")
    if x.shape[1] > mc.frames or x.shape[2] != mc.joints or x.shape[4] != mc.channels:
        raise ShapeError(
            f"{name} {tuple(x.shape)} does not fit the model (frames<={mc.frames}, joints={mc.joints}, "
            f"channels={mc.channels})"
        )
    if not torch.isfinite(x).all():
        raise GshoiError(f"{name} contains NaN or inf values: rebuild the representation cache")


class _Dist:
    """torchrun environment: world size, rank, local rank; owns the process group if it made it."""

    def __init__(self, device: torch.device | None) -> None:
        import torch.distributed as dist

        self.dist = dist
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local = int(os.environ.get("LOCAL_RANK", "0"))
        self.owned = False
        if device is None:
            device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        if device.type == "cuda" and self.world > 1:
            device = torch.device("cuda", self.local)
            torch.cuda.set_device(device)
        self.device = device
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
            self.owned = True
        if dist.is_available() and dist.is_initialized():
            self.world, self.rank = dist.get_world_size(), dist.get_rank()

    @property
    def active(self) -> bool:
        return self.world > 1

    def close(self) -> None:
        if self.owned and self.dist.is_initialized():
            self.dist.barrier()
            self.dist.destroy_process_group()


def _decay_groups(model: nn.Module, wd: float) -> list[dict]:
    decay, no = [], []
    for name, p in model.named_parameters():
        (decay if p.dim() >= 2 and not name.endswith("_emb") else no).append(p)
    return [{"params": decay, "weight_decay": wd}, {"params": no, "weight_decay": 0.0}]


def train_diffusion(
    train_x: Data,
    val_x: Data | None,
    cfg: TrainConfig,
    out_dir: str | Path,
    *,
    model_cfg: ModelConfig,
    repr_config: dict,
    diffusion_cfg: dict | None = None,
    resume: bool = True,
    device: str | torch.device | None = None,
    progress: bool = True,
    command: str | None = None,
    deadline: Deadline | float | None = None,
) -> dict:
    """Train a :class:`DenoiserNet` on clean representations train_x [N, F, 21, A, C], or (a
    conditional network) on pairs ``{"x": joint corrections [N, F, 21, 3], "cond": noisy features
    [N, F, 21, A, C]}`` (:func:`gshoi.reprs.pairs.load_pair_data`).

    With ``cfg.patience`` > 0, training ends early once that many validations in a row have not
    improved the selection metric (``val_mpjpe_mm`` for pairs, else ``val_loss``); the best EMA
    weights so far are kept in ``out_dir/best`` (a checkpoint directory for inference).

    Writes checkpoints to ``out_dir`` every ``cfg.ckpt_every`` steps and at the end (rank 0 only),
    resuming from the checkpoint there when ``resume``. Returns a summary dict (steps, losses,
    wall time, parameter hash, ...). Under torchrun it trains with DDP across the ranks.
    ``deadline`` (a :class:`~gshoi.deadline.Deadline` or seconds) stops it cleanly after a step:
    that step is checkpointed and :class:`~gshoi.errors.Stopped` is raised (``result``: the summary).
    """
    _check_data(train_x, "train_x", model_cfg)
    if val_x is not None:
        _check_data(val_x, "val_x", model_cfg)
    out = Path(out_dir)
    env = _Dist(torch.device(device) if device is not None else None)
    threads_before = torch.get_num_threads()
    try:
        return _train(
            train_x, val_x, cfg, out, model_cfg, repr_config, diffusion_cfg, resume, env, progress, command,
            Deadline.of(deadline),
        )  # fmt: skip
    finally:
        torch.set_num_threads(threads_before)
        env.close()


def _train(
    train_x, val_x, cfg, out, model_cfg, repr_config, diffusion_cfg, resume, env, progress, command, deadline
):
    from tqdm.auto import tqdm

    dev, rank, world = env.device, env.rank, env.world
    if dev.type == "cpu" and (cfg.threads or world > 1):
        torch.set_num_threads(cfg.threads or max(1, _cpu_count() // world))
    if cfg.batch < world:
        raise GshoiError(f"--batch {cfg.batch} is smaller than the number of ranks ({world})")
    local_batch = cfg.batch // world
    diffusion = GaussianDiffusion.from_config(diffusion_cfg or {})
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(cfg.seed)
        model = DenoiserNet(model_cfg)
    if cfg.normalize:
        model.set_normalization(*channel_stats(train_x if isinstance(train_x, Tensor) else train_x["cond"]))
        if model_cfg.conditional:  # one length for all three axes: the RMS of a correction component
            model.set_residual_scale(float(train_x["x"].double().pow(2).mean().sqrt()))
    resuming = resume and ((out / "train_state.safetensors").is_file() or (out / "state.json").is_file())
    if cfg.init and not resuming:
        _init_from(model, Path(cfg.init), model_cfg)
    model = model.to(dev)
    ema = copy.deepcopy(model).requires_grad_(False)
    opt = torch.optim.AdamW(_decay_groups(model, cfg.weight_decay), lr=cfg.lr, betas=(0.9, 0.999))

    start, wall_before, history, recent = 0, 0.0, [], []
    if resuming:
        old = read_train_state(out)
        if "model" not in old:  # checkpoints before the state carried the network config
            old = {**read_config(out), **old}
        if old.get("model") != model_cfg.to_dict():
            raise GshoiError(
                f"{out} holds a checkpoint of a different network ({old.get('model')}); "
                "use the same sizes, another --out, or --no-resume"
            )
        if old.get("representation") != repr_config:
            raise GshoiError(f"{out} was trained on another representation ({old.get('representation')}); "
                             "use another --out or --no-resume")  # fmt: skip
        state = load_train_state(out, model, ema=ema, optimizer=opt)
        start, wall_before = int(state["step"]), float(state.get("wall_time_s", 0.0))
        history = list(state.get("val_history", []))
        recent = [float(v) for v in state.get("recent_losses", [])]  # the log window in progress
        log.info("resuming from %s at step %d", out, start)
    elif (out / "config.json").exists() and rank == 0:
        log.warning("%s already holds a checkpoint; starting from scratch and overwriting it", out)

    net: nn.Module = model
    if env.active:
        from torch.nn.parallel import DistributedDataParallel

        net = DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)
    cmd = command if command is not None else shlex.join(sys.argv)
    base_cfg = {
        "model": model_cfg.to_dict(),
        "representation": repr_config,
        "diffusion": diffusion.config,
        "train": dataclasses.asdict(cfg),
        "command": cmd,
        "world_size": world,
        "data": {
            "train_windows": _count(train_x),
            "val_windows": _count(val_x) if val_x is not None else 0,
        },
        "versions": installed_versions(),
    }
    if model_cfg.conditional:  # what the denoiser runs by default: the setting validation measured
        base_cfg["inference"] = {"t0": int(cfg.val_t0), "steps": int(cfg.val_steps)}
    t_start = time.perf_counter()
    last_val: dict = history[-1] if history else {}

    def wall() -> float:
        return wall_before + time.perf_counter() - t_start

    def checkpoint(step: int) -> None:
        if rank != 0:
            return
        extra = {"wall_time_s": wall(), "val_loss": last_val.get("val_loss")}
        save_checkpoint(
            out, model, ema=ema, optimizer=opt, config={**base_cfg, **extra}, step=step,
            state={"wall_time_s": wall(), "val_history": history, "recent_losses": recent},
        )  # fmt: skip

    metric = "val_mpjpe_mm" if model_cfg.conditional else "val_loss"

    def validate(step: int) -> None:
        nonlocal last_val
        if rank != 0 or val_x is None:
            return
        v = validation_loss(ema, diffusion, val_x, cfg, dev)
        best = min((h[metric] for h in history if metric in h), default=math.inf)
        last_val = {"step": step, **v}
        history.append(last_val)
        rec = {"step": step, "wall_time_s": round(wall(), 2)}
        rec.update({k: v[k] for k in ("val_loss", "val_mpjpe_mm", "val_input_mm") if k in v})
        _append_log(out, rec)
        if cfg.patience and v[metric] < best:
            extra = {"wall_time_s": wall(), "val": {k: v[k] for k in rec if k.startswith("val_")}}
            save_checkpoint(out / "best", ema, config={**base_cfg, **extra}, step=step)

    def no_progress() -> bool:
        """Whether the last ``patience`` validations all failed to beat the best before them."""
        if not cfg.patience or rank != 0:
            return False
        vals = [h[metric] for h in history if metric in h]
        if len(vals) <= cfg.patience:
            return False
        return min(vals[-cfg.patience :]) >= min(vals[: -cfg.patience])

    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        if remove_stale_temps(out, recursive=False):
            log.info("removed temporary files of an interrupted save in %s", out)
        _trim_log(out, start)
    net.train()
    losses: list[float] = []
    bar = tqdm(
        total=cfg.steps, initial=start, desc="train", disable=not progress or rank != 0, dynamic_ncols=True
    )
    step_times: list[float] = []
    saved, stopped_at, early_at = start, None, None
    with torch.random.fork_rng(devices=[dev] if dev.type == "cuda" else []):  # the caller's RNG is kept
        for step in range(start, cfg.steps):
            t0 = time.perf_counter()
            g = _step_generator(cfg.seed, rank, step)
            torch.manual_seed((_step_seed(cfg.seed, rank, step) + 1) % 2**63)  # dropout: resumable too
            idx = torch.randint(0, _count(train_x), (local_batch,), generator=g)
            b = _rows(train_x, idx, dev)
            lr = lr_at(step, cfg)
            for group in opt.param_groups:
                group["lr"] = lr
            loss = diffusion.loss(net, b["x"], g, cond=b.get("cond"))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            opt.step()
            decay = min(cfg.ema_decay, (1 + step) / (10 + step))
            with torch.no_grad():
                for pe, pm in zip(ema.parameters(), model.parameters(), strict=True):
                    pe.lerp_(pm, 1.0 - decay)
                for be, bm in zip(ema.buffers(), model.buffers(), strict=True):
                    be.copy_(bm)
            lv = float(loss.detach())
            if not math.isfinite(lv):
                raise GshoiError(
                    f"training diverged at step {step} (loss {lv}); lower --lr or check the data"
                )
            losses.append(lv)
            recent.append(lv)
            step_times.append(time.perf_counter() - t0)
            done = step + 1
            if done % cfg.log_every == 0 or done == cfg.steps:
                mean = sum(recent) / len(recent)
                bar.set_postfix(loss=f"{mean:.4f}", lr=f"{lr:.2e}")
                if rank == 0:
                    _append_log(out, {"step": done, "loss": mean, "lr": lr, "wall_time_s": round(wall(), 2)})
                recent = []
            bar.update(1)
            if done % cfg.val_every == 0 or done == cfg.steps:
                validate(done)
            if done % cfg.ckpt_every == 0 or done == cfg.steps:
                checkpoint(done)
                saved = done
            early = done < cfg.steps and done % cfg.val_every == 0 and no_progress()
            if early:
                log.info(
                    "no %s improvement in %d validations: stopping at step %d", metric, cfg.patience, done
                )
                if saved != done:
                    checkpoint(done)
                    saved = done
                early_at = done
                break
            if done < cfg.steps and _should_stop(deadline, env):
                if saved != done:
                    checkpoint(done)
                    saved = done
                stopped_at = done
                break
    bar.close()
    if start >= cfg.steps and rank == 0:
        log.info("%s is already trained to step %d (>= --steps %d)", out, start, cfg.steps)
    tail = losses[-min(len(losses), cfg.log_every) :]
    summary = {
        "out": str(out),
        "start_step": start,
        "step": stopped_at
        if stopped_at is not None
        else early_at
        if early_at is not None
        else max(start, cfg.steps),
        "steps_run": len(losses),
        "world_size": world,
        "rank": rank,
        "parameters": model.num_parameters(),
        "first_loss": losses[0] if losses else None,
        "final_loss": sum(tail) / len(tail) if tail else None,
        "val_loss": last_val.get("val_loss"),
        "wall_time_s": wall(),
        "step_time_s": sorted(step_times)[len(step_times) // 2] if step_times else None,
        "threads": torch.get_num_threads(),
        "device": str(dev),
        "param_hash": param_hash(model),
        "stopped": stopped_at is not None,
        "early_stop_step": early_at,
    }
    if history and any(metric in h for h in history):
        best = min((h for h in history if metric in h), key=lambda h: h[metric])
        summary["best"] = {
            k: best[k] for k in ("step", "val_loss", "val_mpjpe_mm", "val_input_mm") if k in best
        }
    if stopped_at is not None:
        raise Stopped(
            f"training stopped ({deadline.reason}) at step {stopped_at} of {cfg.steps}; the checkpoint of "
            f"that step is in {out}: rerun the same command to resume",
            result=summary,
        )
    return summary


def _init_from(model: nn.Module, path: Path, model_cfg: ModelConfig) -> None:
    """Start from the inference weights of the checkpoint directory ``path`` (fine-tuning).

    Its data scales (``x_mean``/``x_std``, ``res_std``) come with the weights, which were trained
    under them; the optimiser, schedule and step count start afresh."""
    theirs = read_config(path).get("model")
    if theirs != model_cfg.to_dict():
        raise GshoiError(
            f"--init {path} holds a different network ({theirs}); fine-tuning needs the same sizes "
            f"({model_cfg.to_dict()})"
        )
    model.load_state_dict(load_checkpoint(path)[0].state_dict())  # checked: header, shapes, finite
    log.info("starting from the weights of %s", path)


def _should_stop(deadline: Deadline, env: _Dist) -> bool:
    """Whether to stop now; under DDP every rank stops at the same step (any rank's stop counts)."""
    stop = deadline.expired()
    if env.active:
        flag = torch.tensor([1.0 if stop else 0.0], device=env.device)
        env.dist.all_reduce(flag, op=env.dist.ReduceOp.MAX)
        stop = bool(flag.item() > 0)
        if stop and deadline.reason is None:
            deadline.cancel("another rank stopped")
    return stop


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _trim_log(out: Path, step: int) -> None:
    """Keep log.jsonl's records up to ``step`` (the checkpoint a run starts from): a resumed run
    rewrites the later ones, so a kill neither duplicates records nor leaves a torn last line."""
    path = out / "log.jsonl"
    if not path.is_file():
        return
    keep = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("step"), int) and rec["step"] <= step:
            keep.append(line + "\n")
    atomic_write(path, "".join(keep))


def _append_log(out: Path, rec: dict) -> None:
    with open(out / "log.jsonl", "a") as fh:
        fh.write(json.dumps(rec) + "\n")
