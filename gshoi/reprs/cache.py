"""Training cache: clean-window features precomputed once (rendering is the slow part).

The clean J2GS features of a training window never change between epochs, so they are
built once — ``draws`` random anchor draws per window as augmentation — and stored as
``<data_dir>/cache/<repr>-<split>-<hash>.safetensors`` with a JSON sidecar. The hash covers
everything that changes the result (representation config, split, window, stride, draws,
seed, the split's sequence ids and the cache format); a file whose sidecar matches is
reused, anything else is rebuilt.

Tensors: ``x [N, F, 21, A, C]`` float32 features, ``joints [N, F, 21, 3]`` the clean
window, ``anchor_idx [N, A]``, ``sequence [N]`` (index into the sidecar's ``sequences``),
``start [N]`` (first frame), ``draw [N]``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.io import atomic_path, atomic_write
from gshoi.reprs.base import window_starts

__all__ = ["CACHE_VERSION", "build_cache", "cache_path", "load_cache_file", "load_training_data"]

log = logging.getLogger(__name__)

CACHE_VERSION = 1


def _key(repr_config: dict, split: str, window: int, stride: int, draws: int, seed: int, sids: list[str]):
    return {
        "version": CACHE_VERSION,
        "repr": repr_config,
        "split": split,
        "window": window,
        "stride": stride,
        "draws": draws,
        "seed": seed,
        "sequences": sids,
    }


def _hash(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]


def cache_path(data_dir: str | Path, split: str, repr, *, window=10, stride=5, draws=2, seed=0) -> Path:
    """Where :func:`build_cache` keeps (or would keep) this cache."""
    from gshoi.data.dataset import Dataset

    ds = Dataset.open(data_dir)
    key = _key(repr.config, split, window, stride, draws, seed, ds.sequences(split))
    return Path(data_dir) / "cache" / f"{repr.name}-{split}-{_hash(key)}.safetensors"


def _window_seed(seed: int, sid: str, start: int, draw: int) -> int:
    h = hashlib.sha256(f"{seed}/{sid}/{start}/{draw}".encode()).digest()
    return int.from_bytes(h[:8], "little") & ((1 << 63) - 1)


def _load(path: Path, key: dict) -> dict[str, Tensor] | None:
    side = path.with_suffix(".json")
    if not (path.is_file() and side.is_file()):
        return None
    try:
        meta = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError):
        log.warning("cache sidecar %s is unreadable; rebuilding", side)
        return None
    if meta.get("key") != key:
        log.info("cache %s was built with other settings; rebuilding", path)
        return None
    from safetensors.torch import load_file

    try:
        return load_file(str(path))
    except Exception as exc:  # truncated or foreign file
        log.warning("cache %s is unreadable (%s); rebuilding", path, exc)
        return None


def build_cache(
    data_dir: str | Path,
    split: str,
    repr,
    *,
    window: int = 10,
    stride: int = 5,
    draws: int = 2,
    seed: int = 0,
    progress: bool = True,
    device: str | torch.device | None = None,
) -> dict[str, Tensor]:
    """Clean features of every window of ``split``, built once and cached (module docstring).

    ``repr``: a representation (``get_representation(...)``). ``device``: where contexts are
    built (default CPU; "cuda" renders with the torch backend). Returned tensors are on the CPU.
    """
    from safetensors.torch import save_file
    from tqdm.auto import tqdm

    from gshoi.data.dataset import Dataset

    if draws < 1:
        raise GshoiError(f"draws must be ≥ 1, got {draws}")
    ds = Dataset.open(data_dir)
    sids = ds.sequences(split)
    if not sids:
        raise GshoiError(f"{data_dir}: split {split!r} has no sequences")
    key = _key(repr.config, split, window, stride, draws, seed, sids)
    path = Path(data_dir) / "cache" / f"{repr.name}-{split}-{_hash(key)}.safetensors"
    hit = _load(path, key)
    if hit is not None:
        log.info("using cached %s (%d windows)", path, len(hit["x"]))
        return hit
    dev = torch.device(device) if device is not None else torch.device("cpu")
    jobs = []  # (sequence index, sid, start)
    tracks: dict[str, Tensor] = {}
    for si, sid in enumerate(sids):
        kp = torch.as_tensor(ds.load_track(sid, "gt").keypoints, dtype=torch.float32)
        starts = window_starts(kp.shape[0], window, stride)
        if not starts:
            log.warning("sequence %s has %d frames < window %d; skipped", sid, kp.shape[0], window)
        tracks[sid] = kp
        jobs += [(si, sid, s) for s in starts]
    if not jobs:
        raise GshoiError(f"{data_dir}: no sequence of split {split!r} has ≥ {window} frames")
    gauss: dict[str, Any] = {}
    out: dict[str, list[Tensor]] = {k: [] for k in ("x", "joints", "anchor_idx", "sequence", "start", "draw")}
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs) * draws, desc=f"cache {repr.name}/{split}", unit="win", disable=not progress)
    for si, sid, start in jobs:
        oid = ds.object_of(sid)
        if oid not in gauss:
            gauss.clear()  # sequences are sorted by object mostly; keep one object's Gaussians
            gauss[oid] = ds.object_gaussians(oid).to(device=dev, dtype=torch.float32)
        J = tracks[sid][start : start + window].to(dev)
        for d in range(draws):
            gen = torch.Generator().manual_seed(_window_seed(seed, sid, start, d))
            ctx = repr.context(J, gauss[oid], generator=gen)
            x = repr.encode(J, ctx)
            out["x"].append(x.float().cpu())
            out["joints"].append(J.cpu())
            out["anchor_idx"].append(ctx.anchor_idx.cpu())
            for k, v in (("sequence", si), ("start", start), ("draw", d)):
                out[k].append(torch.tensor(v, dtype=torch.long))
            bar.update(1)
    bar.close()
    result = {k: torch.stack(v).contiguous() for k, v in out.items()}
    with atomic_path(path) as tmp:  # the tensors first, then the sidecar that validates them
        save_file(result, str(tmp), metadata={"key_hash": _hash(key)})
    meta = {"key": key, "windows": len(jobs), "samples": len(result["x"]),
            "shape": list(result["x"].shape), "build_s": round(time.perf_counter() - t0, 2)}  # fmt: skip
    atomic_write(path.with_suffix(".json"), json.dumps(meta, indent=2))
    log.info("wrote %s (%s) in %.1f s", path, meta["shape"], meta["build_s"])
    return result


def load_cache_meta(path: str | Path) -> dict[str, Any]:
    """The sidecar of a cache file (settings, sequence ids, build time)."""
    side = Path(path).with_suffix(".json")
    try:
        return json.loads(side.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{side}: cache sidecar missing or not JSON ({exc})") from exc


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


def load_training_data(
    *,
    data: str | Path | None = None,
    train_cache: str | Path | None = None,
    val_cache: str | Path | None = None,
    repr_name: str = "j2gs",
    window: int = 10,
    stride: int = 5,
    draws: int = 1,
    seed: int = 0,
    progress: bool = True,
) -> tuple[Tensor, Tensor | None, dict]:
    """Training windows ``(train_x, val_x | None, repr_config)`` from cache files or a dataset.

    With ``train_cache`` the features are read as they are; otherwise the clean features of
    ``data``'s train (and val, if any) split are built or reused (:func:`build_cache`).
    """
    if train_cache:
        train_x = load_cache_file(train_cache)
        val_x = load_cache_file(val_cache) if val_cache else None
        rc = {"name": repr_name, "config": {}, "source": {"train_cache": str(train_cache)}}
        return train_x, val_x, rc
    if not data:
        raise GshoiError("training needs --data DIR (a gshoi dataset) or --train-cache FILE")
    from gshoi.data.dataset import Dataset
    from gshoi.reprs.registry import get_representation

    ds = Dataset.open(data)
    rep = get_representation(repr_name)
    kw = {"window": window, "stride": stride, "draws": draws, "seed": seed}
    train_x = build_cache(data, "train", rep, progress=progress, **kw)["x"]
    val_x = None
    if ds.sequences("val"):
        val_x = build_cache(data, "val", rep, progress=progress, **kw)["x"]
    else:
        log.warning("%s has no 'val' sequences: training without a validation loss", data)
    rc = {"name": rep.name, "config": dict(rep.config), "cache": kw}
    return train_x.float(), (val_x.float() if val_x is not None else None), rc
