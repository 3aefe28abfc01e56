"""Checkpoint directories: safetensors weights + JSON, never pickle.

Layout of a checkpoint directory::

    model.safetensors        weights used for inference (the EMA weights when training kept them)
    config.json              {"format": "gshoi-diffusion", "version", "model", "representation",
                              "diffusion", "train", "step", "wall_time_s", "command", ...}
    train_state.safetensors  (training only) raw weights "model.*", EMA weights "ema.*", optimizer
                             tensors "optim.*"; its metadata "state" holds state.json's content
    state.json               (training only) optimizer param groups and scalar state, step

Every file is written atomically (:func:`gshoi.io.atomic_path`: a temporary file, fsync,
``os.replace``), so a crash mid-save never leaves a partial file. train_state.safetensors alone is
the resume point: it holds everything a resumed run needs (weights, EMA, optimizer, step, the
JSON state), so a kill between the files of one save cannot pair the tensors of one step with the
state of another. It is written first, then state.json, model.safetensors and config.json. Each
file records the step.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import time
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from gshoi.config import finite_number, short_repr
from gshoi.errors import FileFormatError, MissingFileError
from gshoi.io import atomic_path, atomic_write, read_json

from .model import DenoiserNet, ModelConfig

__all__ = [
    "FORMAT",
    "load_checkpoint",
    "load_step",
    "load_train_state",
    "read_config",
    "read_train_state",
    "save_checkpoint",
]

log = logging.getLogger(__name__)

FORMAT = "gshoi-diffusion"
VERSION = 1


def _module(m: nn.Module) -> nn.Module:
    return getattr(m, "module", m)


def _state(m: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().to("cpu").contiguous() for k, v in _module(m).state_dict().items()}


def _write_json(path: Path, obj: Any) -> None:
    atomic_write(path, json.dumps(obj, indent=1, sort_keys=False))


def _write_tensors(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, str]) -> None:
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata=meta)


def _optim_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Split an optimizer state_dict into tensors (safetensors) and JSON-able rest."""
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for key, val in st.items():
            if isinstance(val, torch.Tensor):
                tensors[f"optim.{pid}.{key}"] = val.detach().to("cpu").contiguous()
            else:
                scalars.setdefault(str(pid), {})[key] = val
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def save_checkpoint(
    directory: str | Path,
    model: nn.Module,
    *,
    ema: nn.Module | None = None,
    optimizer: torch.optim.Optimizer | None = None,
    config: dict,
    step: int,
    state: dict | None = None,
) -> Path:
    """Write a checkpoint directory (see the module docstring); returns it.

    ``config`` is stored as config.json with ``format``, ``version`` and ``step`` added; it must
    contain ``"model"`` (a :class:`ModelConfig` dict). ``state`` (JSON-able) joins state.json
    (and train_state.safetensors' metadata), with the config's "model" and "representation".
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "step": str(int(step))}
    weights = _state(ema if ema is not None else model)
    if optimizer is not None or ema is not None:
        tensors = {f"model.{k}": v for k, v in _state(model).items()}
        if ema is not None:  # (cloned if it is the model itself: safetensors refuses shared storage)
            tensors.update({f"ema.{k}": v.clone() if ema is model else v for k, v in weights.items()})
        js: dict[str, Any] = {"step": int(step), "has_ema": ema is not None}
        js.update({k: config[k] for k in ("model", "representation") if k in config})
        if optimizer is not None:
            ot, rest = _optim_tensors(optimizer)
            tensors.update(ot)
            js["optimizer"] = rest
        js.update(state or {})
        _write_tensors(d / "train_state.safetensors", tensors, {**meta, "state": json.dumps(js)})
        _write_json(d / "state.json", js)
    _write_tensors(d / "model.safetensors", weights, meta)
    cfg = {"format": FORMAT, "version": VERSION, **config, "step": int(step), "saved_at": time.time()}
    _write_json(d / "config.json", cfg)
    return d


def read_config(directory: str | Path) -> dict:
    """config.json of a checkpoint directory, checked; clear errors for a missing dir/file or bad JSON."""
    d = Path(directory)
    if not d.exists():
        raise MissingFileError(f"checkpoint directory {d} does not exist (train one with `gshoi train`)")
    if not d.is_dir():
        raise FileFormatError(f"checkpoint {d} is not a directory: pass the directory holding config.json")
    path = d / "config.json"
    if not path.is_file():
        raise MissingFileError(f"{path} is missing: {d} is not a gshoi diffusion checkpoint")
    cfg = read_json(path)
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        raise FileFormatError(
            f"{path}: 'format' must be {FORMAT!r}; this is not a gshoi diffusion checkpoint"
        )
    version = cfg.get("version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        raise FileFormatError(f"{path}: 'version' must be an integer, got {short_repr(version)}")
    if version > VERSION:
        raise FileFormatError(f"{path}: checkpoint version {version} is newer than this gshoi ({VERSION})")
    if "model" not in cfg:
        raise FileFormatError(f"{path}: the 'model' section (network sizes) is missing")
    _check_sections(cfg, path)
    return cfg


#: Largest diffusion length a checkpoint may declare (the schedule's buffers are [T]).
MAX_DIFFUSION_STEPS = 100_000


def _check_sections(cfg: dict, path: Path) -> None:
    """The sections the loaders use: ``model`` (network sizes), ``diffusion`` and ``representation``."""
    try:
        ModelConfig.from_dict(cfg["model"])
    except FileFormatError as exc:
        raise FileFormatError(f"{path}: 'model' section: {exc}") from exc

    def section(name: str) -> dict:
        v = cfg.get(name, {})
        if not isinstance(v, dict):
            raise FileFormatError(f"{path}: {name!r} must be an object, got {type(v).__name__}")
        return v

    def number(v: Any) -> bool:
        return finite_number(v)

    diff = section("diffusion")
    T = diff.get("T", 1000)
    if isinstance(T, bool) or not isinstance(T, int) or not 2 <= T <= MAX_DIFFUSION_STEPS:
        raise FileFormatError(
            f"{path}: diffusion.T = {short_repr(T)} must be an integer in [2, {MAX_DIFFUSION_STEPS}]"
        )
    for key in ("beta_start", "beta_end"):
        if key in diff and not number(diff[key]):
            raise FileFormatError(
                f"{path}: diffusion.{key} = {short_repr(diff[key])} must be a finite number"
            )
    if not isinstance(diff.get("schedule", "linear"), str):
        raise FileFormatError(f"{path}: diffusion.schedule = {short_repr(diff['schedule'])} must be a string")
    rep = section("representation")
    if not isinstance(rep.get("name", ""), str):
        raise FileFormatError(f"{path}: representation.name = {short_repr(rep['name'])} must be a string")
    conf = rep.get("config", {})
    if not isinstance(conf, dict):
        raise FileFormatError(f"{path}: representation.config must be an object, got {type(conf).__name__}")
    for k, v in conf.items():
        if not (isinstance(v, str | bool) or number(v)):
            raise FileFormatError(
                f"{path}: representation.config.{k} = {short_repr(v)} must be a finite number, a string "
                "or true/false"
            )
    pairs = rep.get("pairs", {})
    if not isinstance(pairs, dict):
        raise FileFormatError(f"{path}: representation.pairs must be an object, got {type(pairs).__name__}")
    for key in ("fps",):
        if key in pairs and not (number(pairs[key]) and pairs[key] > 0):
            raise FileFormatError(
                f"{path}: representation.pairs.{key} = {short_repr(pairs[key])} must be > 0"
            )
    _check_weights(pairs.get("prefit"), f"{path}: representation.pairs.prefit", optional=True)
    inf = section("inference")
    for key, hi in (("t0", T - 1), ("steps", T)):  # t0 indexes this checkpoint's own schedule
        v = inf.get(key, 1)
        if isinstance(v, bool) or not isinstance(v, int) or not (0 if key == "t0" else 1) <= v <= hi:
            raise FileFormatError(f"{path}: inference.{key} = {short_repr(v)} must be an integer in range")
    _check_weights(inf.get("fit"), f"{path}: inference.fit", optional=True)
    for key in ("gain", "online_gain"):  # the correction's scale (gshoi.denoiser, gshoi.online)
        if key in inf and not (number(inf[key]) and 0 <= inf[key] <= 2):
            raise FileFormatError(
                f"{path}: inference.{key} = {short_repr(inf[key])} must be a number in [0, 2]"
            )


def _check_weights(v: Any, where: str, *, optional: bool) -> None:
    """A pose-fit setting: an object of finite, non-negative numbers (``order``/``iterations``: ints)."""
    if v is None and optional:
        return
    if not isinstance(v, dict):
        raise FileFormatError(f"{where} must be an object, got {type(v).__name__}")
    for k, x in v.items():
        ok = finite_number(x) and x >= 0 and (k not in ("order", "iterations") or isinstance(x, int))
        if k not in ("trans", "rot", "fingers", "order", "iterations") or not ok:
            raise FileFormatError(
                f"{where}.{k} = {short_repr(x)}: expected trans/rot/fingers >= 0, order, iterations"
            )


#: safetensors dtypes a weight may be stored in (they are cast to the network's float32).
_FLOAT_DTYPES = {"F16": 2, "BF16": 2, "F32": 4, "F64": 8}


def _check_header(path: Path, expected: dict[str, tuple[int, ...]], model: str = "") -> None:
    """Compare a safetensors file's header with the network's tensors before reading any weight.

    Names, shapes, dtypes and byte ranges are checked against ``expected`` and the file's size,
    so a header cannot make the loader allocate more than the file holds; errors name the tensor.
    """
    if not path.is_file():
        raise MissingFileError(f"{path} is missing: the checkpoint is incomplete")
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(8)
        n = int.from_bytes(head, "little") if len(head) == 8 else -1
        if not 0 < n <= size - 8:
            raise FileFormatError(
                f"{path}: not a safetensors file (its header length {n} does not fit a {size}-byte file)"
            )
        try:
            header = json.loads(f.read(n))
        except (ValueError, RecursionError) as exc:
            raise FileFormatError(f"{path}: not a safetensors file (its header is not JSON: {exc})") from exc
    if not isinstance(header, dict):
        raise FileFormatError(f"{path}: not a safetensors file (its header is not a JSON object)")
    data = size - 8 - n
    found = {k: v for k, v in header.items() if k != "__metadata__"}
    missing = sorted(set(expected) - set(found))
    unexpected = sorted(set(found) - set(expected))
    if missing or unexpected:
        raise FileFormatError(
            f"{path}: weights do not match the network in config.json "
            f"(missing {missing[:5]}, unexpected {[short_repr(u) for u in unexpected[:5]]})"
        )
    spans: list[tuple[int, int, str]] = []
    for name, shape in expected.items():
        e = found[name]
        ok = isinstance(e, dict) and e.get("dtype") in _FLOAT_DTYPES
        offs = e.get("data_offsets") if ok else None
        ok = ok and isinstance(offs, list) and len(offs) == 2 and all(type(o) is int for o in offs)
        if not ok:
            raise FileFormatError(
                f"{path}: tensor {name!r}: entry {short_repr(e)} needs a float dtype "
                f"({sorted(_FLOAT_DTYPES)}) and data_offsets [start, end]"
            )
        if e.get("shape") != list(shape):
            raise FileFormatError(
                f"{path}: tensor {name!r} has shape {short_repr(e.get('shape'))} but config.json's model "
                f"({model}) needs {shape}; the weights and config.json come from different models"
            )
        start, end = offs
        if not (0 <= start <= end <= data) or end - start != math.prod(shape) * _FLOAT_DTYPES[e["dtype"]]:
            raise FileFormatError(
                f"{path}: tensor {name!r}: data_offsets {offs} do not hold a {e['dtype']} tensor of shape "
                f"{shape} within the file's {data} bytes of data"
            )
        spans.append((start, end, name))
    spans.sort()
    for (_, end, a), (start, _, b) in itertools.pairwise(spans):
        if start < end:
            raise FileFormatError(f"{path}: tensor {b!r}'s data_offsets overlap those of tensor {a!r}")


def _read_tensors(path: Path, device=None) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise MissingFileError(f"{path} is missing: the checkpoint is incomplete")
    try:
        return load_file(str(path), device=str(device) if device is not None else "cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a readable safetensors file ({exc})") from exc


def _load_into(module: nn.Module, sd: dict[str, torch.Tensor], path: Path) -> None:
    for k, v in sd.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            raise FileFormatError(f"{path}: tensor {k!r} holds NaN or Inf values")
    if "x_std" in sd and bool((sd["x_std"] <= 0).any()):
        raise FileFormatError(f"{path}: tensor 'x_std' (per-channel data scale) must be positive")
    own = module.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    if missing or unexpected:
        raise FileFormatError(
            f"{path}: weights do not match the network in config.json "
            f"(missing {missing[:5]}, unexpected {unexpected[:5]})"
        )
    for k, v in own.items():
        if tuple(sd[k].shape) != tuple(v.shape):
            raise FileFormatError(
                f"{path}: tensor {k!r} has shape {tuple(sd[k].shape)} but config.json's model needs "
                f"{tuple(v.shape)}; the weights and config.json come from different models"
            )
    module.load_state_dict(sd)


def load_checkpoint(
    directory: str | Path, device: str | torch.device | None = None
) -> tuple[DenoiserNet, dict]:
    """Load the inference network of a checkpoint directory → (model in eval mode, config dict)."""
    d = Path(directory)
    cfg = read_config(d)
    mc = ModelConfig.from_dict(cfg["model"])
    with torch.device("meta"):  # shapes only: compared with the file's header before anything is read
        expected = {k: tuple(v.shape) for k, v in DenoiserNet(mc).state_dict().items()}
    sizes = ", ".join(f"{k}={v}" for k, v in mc.to_dict().items())
    _check_header(d / "model.safetensors", expected, sizes)
    model = DenoiserNet(mc)
    _load_into(model, _read_tensors(d / "model.safetensors"), d / "model.safetensors")
    if device is not None:
        model = model.to(device)
    model.eval()
    return model, cfg


def read_train_state(directory: str | Path) -> dict:
    """The JSON training state of a checkpoint directory (step, optimizer scalars, history, ...).

    It comes from train_state.safetensors' metadata, which is written in one piece with the tensors
    it describes; state.json (older checkpoints have only that) is the fallback.
    """
    d = Path(directory)
    path, sp = d / "train_state.safetensors", d / "state.json"
    if path.is_file():
        from safetensors import safe_open

        try:
            with safe_open(str(path), framework="pt") as fh:
                meta = fh.metadata() or {}
        except (SafetensorError, OSError, ValueError) as exc:
            raise FileFormatError(f"{path}: not a readable safetensors file ({exc})") from exc
        if "state" in meta:
            try:
                state = json.loads(meta["state"])
            except json.JSONDecodeError as exc:
                raise FileFormatError(f"{path}: the 'state' metadata is not JSON ({exc})") from exc
            if not isinstance(state, dict) or "step" not in state:
                raise FileFormatError(f"{path}: the 'state' metadata lacks the step")
            return state
    if not sp.is_file():
        raise MissingFileError(f"{sp} is missing: {d} holds no training state to resume (use --no-resume)")
    state = read_json(sp)
    if not isinstance(state, dict) or "step" not in state:
        raise FileFormatError(f"{sp}: not a training state (no 'step')")
    return state


def load_train_state(
    directory: str | Path,
    model: nn.Module,
    *,
    ema: nn.Module | None = None,
    optimizer: torch.optim.Optimizer | None = None,
) -> dict:
    """Restore raw weights, EMA weights and optimizer state in place; returns the training state
    (:func:`read_train_state`)."""
    d = Path(directory)
    state = read_train_state(d)
    path = d / "train_state.safetensors"
    tensors = _read_tensors(path)
    step = load_step(path)
    if step is not None and step != int(state["step"]):  # only possible with a state.json of old gshoi
        raise FileFormatError(
            f"{path} is from step {step} but {d / 'state.json'} from step {state['step']} (a save was "
            "interrupted); use --no-resume"
        )
    raw = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
    _load_into(_module(model), raw, path)
    if ema is not None:
        ema_sd = {k[len("ema.") :]: v for k, v in tensors.items() if k.startswith("ema.")}
        if ema_sd:
            _load_into(ema, ema_sd, path)
        else:  # checkpoints before "ema.*": the EMA weights are model.safetensors
            src = d / "model.safetensors"
            _load_into(ema, _read_tensors(src) if state.get("has_ema") else raw, src)
    if optimizer is not None and "optimizer" in state:
        rest = state["optimizer"]
        st: dict[int, dict[str, Any]] = {}
        for k, v in tensors.items():
            if k.startswith("optim."):
                _, pid, key = k.split(".", 2)
                st.setdefault(int(pid), {})[key] = v
        for pid, sc in rest.get("scalars", {}).items():
            st.setdefault(int(pid), {}).update(sc)
        try:
            optimizer.load_state_dict({"state": st, "param_groups": rest["param_groups"]})
        except (KeyError, ValueError) as exc:
            raise FileFormatError(f"{d}: optimizer state does not fit this model ({exc})") from exc
    return state


def load_step(path: str | Path) -> int | None:
    """The step recorded in a checkpoint safetensors file's metadata, or None."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as fh:
            step = (fh.metadata() or {}).get("step")
    except (SafetensorError, OSError, ValueError) as exc:
        raise FileFormatError(f"{path}: not a readable safetensors file ({exc})") from exc
    return int(step) if step is not None and str(step).lstrip("-").isdigit() else None
