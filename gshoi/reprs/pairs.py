"""Training pairs for the conditional denoiser: the corruptions it will meet, and the clean answer.

Issue 15, item 1. The first denoiser was trained to remove i.i.d. N(0, 1) noise added to every
(frame, joint, anchor, channel) feature, but a misplaced joint shifts every anchor's feature the
same way, so that noise was unlike anything it met at inference. Here every clean training
track is corrupted ``corruptions`` times with the dataset's own noise models (``paper`` and/or
``tracker``, as written in its manifest, each draw from its own seed; ``clean`` leaves the track
as it is, so the network also learns to leave a clean window alone), and every window is then
built exactly as at inference: the context (anchors, J2GS surface points) from the *noisy*
joints, and ``cond = encode(noisy joints, ctx)``, what the network sees. What it must return is
the joint correction clean − noisy (:func:`training_pairs`; the conditional network diffuses in
joint space, :mod:`gshoi.diffusion.model`).

Tensors: ``cond`` [N, F, 21, A, C] float32; ``joints`` / ``noisy`` [N, F, 21, 3] the clean /
noisy window; ``anchor_idx`` [N, A] long (the context's anchors); ``sequence``, ``start``,
``corruption`` [N] long. They are cached under
``<data>/cache/pairs-<repr>-<tag>-<hash>.safetensors`` like :mod:`gshoi.reprs.cache`.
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

from gshoi.errors import GshoiError
from gshoi.io import atomic_path, atomic_write
from gshoi.reprs.base import window_starts
from gshoi.reprs.cache import _hash, _load, _window_seed

__all__ = [
    "CLEAN",
    "PAIRS_VERSION",
    "build_pairs",
    "dataset_noise_models",
    "load_pair_data",
    "training_pairs",
    "validation_sequences",
]

log = logging.getLogger(__name__)

PAIRS_VERSION = 2
NOISE_KINDS = ("paper", "tracker")
CLEAN = "clean"  # an identity "corruption": the pair (clean, clean), correction zero


def dataset_noise_models(ds, kinds: tuple[str, ...] = NOISE_KINDS) -> list:
    """The noise models the dataset's manifest records, in ``kinds`` order (``None`` for ``clean``)."""
    from gshoi.data.noise import noise_from_dict

    noise = ds.manifest.get("noise") or {}
    models = []
    for kind in kinds:
        if kind == CLEAN:
            models.append(None)
            continue
        if kind not in NOISE_KINDS:
            raise GshoiError(f"unknown noise kind {kind!r}; use {', '.join((*NOISE_KINDS, CLEAN))}")
        entry = noise.get(kind)
        if not isinstance(entry, dict):
            raise GshoiError(f"{ds.root}: the manifest records no {kind!r} noise model; rebuild the dataset")
        models.append(noise_from_dict(entry, ds.pose_pca() if kind == "paper" else None))
    return models


def validation_sequences(ds, fraction: float, seed: int = 0) -> tuple[list[str], list[str]]:
    """(train, val) sequence ids: a ``fraction`` of the train split's *objects* held out for validation.

    The split's own ``val`` sequences are used when it has any. Objects are held out whole, so
    validation measures generalisation to unseen objects as the test split does.
    """
    train = ds.sequences("train")
    if ds.sequences("val"):
        return train, ds.sequences("val")
    if not 0 <= fraction < 1:
        raise GshoiError(f"the validation fraction must be in [0, 1), got {fraction}")
    objects = sorted({ds.object_of(s) for s in train},
                     key=lambda o: hashlib.sha256(f"{seed}/{o}".encode()).hexdigest())  # fmt: skip
    n_val = round(fraction * len(objects))
    if fraction > 0 and len(objects) >= 2:
        n_val = min(max(n_val, 1), len(objects) - 1)
    held = set(objects[:n_val])
    return [s for s in train if ds.object_of(s) not in held], [s for s in train if ds.object_of(s) in held]


def build_pairs(
    data_dir: str | Path,
    sids: list[str],
    repr,
    *,
    noise: tuple[str, ...] = NOISE_KINDS,
    corruptions: int = 4,
    window: int = 10,
    stride: int = 2,
    seed: int = 0,
    tag: str = "train",
    prefit: dict | None = None,
    progress: bool = True,
) -> dict[str, Tensor]:
    """Noisy/clean feature pairs of every window of the sequences ``sids`` (module docstring).

    Corruption k of a sequence uses ``noise[k % len(noise)]``; its seed comes from (seed, sid, k),
    so a rebuild draws the same noise. A kind may repeat (``paper,tracker,paper,tracker,clean``
    with 5 corruptions: one clean copy in five), and corruption k of a list draws what it draws
    in any other list where it is the same kind. ``tag`` only names the cache file. ``prefit`` (the
    settings of a :class:`~gshoi.hand.fit.Smoothness` plus ``iterations``): every noisy track is
    first replaced by the denoiser's pose fit of it, so the network learns to correct what that
    smoothing leaves (the denoiser then runs the same fit before the network).
    """
    from safetensors.torch import save_file
    from tqdm.auto import tqdm

    from gshoi.data.dataset import Dataset
    from gshoi.data.noise import apply_noise

    if corruptions < 1:
        raise GshoiError(f"corruptions must be ≥ 1, got {corruptions}")
    if not sids:
        raise GshoiError(f"{data_dir}: no sequences to build {tag} pairs from")
    ds = Dataset.open(data_dir)
    models = dataset_noise_models(ds, tuple(noise))
    noise_key = [m.to_dict() if m is not None else {"kind": CLEAN} for m in models]
    key = {"version": PAIRS_VERSION, "repr": repr.config, "noise": noise_key,
           "prefit": prefit,
           "corruptions": corruptions, "window": window, "stride": stride, "seed": seed,
           "sequences": list(sids)}  # fmt: skip
    path = Path(data_dir) / "cache" / f"pairs-{repr.name}-{tag}-{_hash(key)}.safetensors"
    hit = _load(path, key)
    if hit is not None:
        log.info("using cached %s (%d pairs)", path, len(hit["cond"]))
        return hit
    names = ("cond", "joints", "noisy", "anchor_idx", "sequence", "start", "corruption")
    out: dict[str, list[Tensor]] = {k: [] for k in names}
    t0 = time.perf_counter()
    bar = tqdm(
        total=len(sids) * corruptions, desc=f"pairs {repr.name}/{tag}", unit="track", disable=not progress
    )
    for si, sid in enumerate(sids):
        gt = ds.load_track(sid, "gt")
        g = ds.object_gaussians(ds.object_of(sid)).to(dtype=torch.float32)
        clean = torch.as_tensor(gt.keypoints, dtype=torch.float32)
        starts = window_starts(clean.shape[0], window, stride)
        if not starts:
            log.warning("sequence %s has %d frames < window %d; skipped", sid, clean.shape[0], window)
        for k in range(corruptions):
            model = models[k % len(models)]
            noisy = gt if model is None else apply_noise(gt, model, _window_seed(seed, sid, -1, k))
            if prefit is not None:
                noisy = prefit_track(noisy, prefit)
            nkp = torch.as_tensor(noisy.keypoints, dtype=torch.float32)
            for s in starts:
                Jn, Jc = nkp[s : s + window], clean[s : s + window]
                gen = torch.Generator().manual_seed(_window_seed(seed, sid, s, k))
                ctx = repr.context(Jn, g, generator=gen)
                for name, v in (("cond", repr.encode(Jn, ctx)), ("joints", Jc), ("noisy", Jn)):
                    out[name].append(v.float().cpu())
                out["anchor_idx"].append(ctx.anchor_idx.cpu())
                for name, v in (("sequence", si), ("start", s), ("corruption", k)):
                    out[name].append(torch.tensor(v, dtype=torch.long))
            bar.update(1)
    bar.close()
    if not out["cond"]:
        raise GshoiError(f"{data_dir}: no sequence of {tag} has ≥ {window} frames")
    result = {k: torch.stack(v).contiguous() for k, v in out.items()}
    with atomic_path(path) as tmp:
        save_file(result, str(tmp), metadata={"key_hash": _hash(key)})
    meta: dict[str, Any] = {"key": key, "pairs": len(result["cond"]), "shape": list(result["cond"].shape),
                            "build_s": round(time.perf_counter() - t0, 2)}  # fmt: skip
    atomic_write(path.with_suffix(".json"), json.dumps(meta, indent=2))
    log.info("wrote %s (%s) in %.1f s", path, meta["shape"], meta["build_s"])
    return result


def load_pair_data(
    data: str | Path,
    repr_name: str = "j2gs",
    *,
    noise: tuple[str, ...] = NOISE_KINDS,
    corruptions: int = 8,
    window: int = 10,
    stride: int = 2,
    seed: int = 0,
    val_fraction: float = 0.2,
    train_fraction: float = 1.0,
    prefit: dict | None = None,
    progress: bool = True,
) -> tuple[dict[str, Tensor], dict[str, Tensor] | None, dict]:
    """``(train pairs, val pairs | None, repr_config)`` for :func:`gshoi.diffusion.train.train_diffusion`.

    Validation pairs come from the dataset's val split, or from ``val_fraction`` of the train
    objects held out whole (:func:`validation_sequences`); they use half the corruptions (at
    least 2) and their own seed, so no validation window repeats a training one.
    ``train_fraction`` < 1 keeps that share of the training sequences (at least one; for learning
    curves), the same validation set.
    """
    from gshoi.data.dataset import Dataset
    from gshoi.reprs.registry import get_representation

    ds = Dataset.open(data)
    rep = get_representation(repr_name)
    train_sids, val_sids = validation_sequences(ds, val_fraction, seed)
    if not 0 < train_fraction <= 1:
        raise GshoiError(f"the training fraction must be in (0, 1], got {train_fraction}")
    if train_fraction < 1:
        order = sorted(train_sids, key=lambda s: hashlib.sha256(f"{seed}/{s}".encode()).hexdigest())
        keep = set(order[: max(1, round(train_fraction * len(order)))])
        train_sids = [s for s in train_sids if s in keep]
    kw = {"noise": tuple(noise), "window": window, "stride": stride, "progress": progress, "prefit": prefit}
    train = build_pairs(data, train_sids, rep, corruptions=corruptions, seed=seed, tag="train", **kw)
    val = None
    if val_sids:
        v = build_pairs(
            data, val_sids, rep, corruptions=max(2, corruptions // 2), seed=seed + 1, tag="val", **kw
        )
        val = training_pairs(v)
    else:
        log.warning(
            "%s: no validation sequences (val split empty, --val-fraction 0): no early stopping", data
        )
    rc = {
        "name": rep.name,
        "config": dict(rep.config),
        "pairs": {"noise": list(noise), "corruptions": corruptions, "window": window, "stride": stride,
                  "seed": seed, "fps": float(ds.manifest.get("preset_config", {}).get("fps", 30.0)),
                  "prefit": prefit,
                  "train_sequences": train_sids, "val_sequences": val_sids},
    }  # fmt: skip
    return training_pairs(train), val, rc


def prefit_track(track, prefit: dict, hand=None):
    """The denoiser's pose fit of a track's own keypoints, with the ``prefit`` smoothness settings.

    ``hand``: the track's hand model (default: the built-in hand of its side)."""
    from gshoi.data.noise import _openhand
    from gshoi.hand.fit import Smoothness, fit_track

    if hand is None:
        if track.hand_model not in ("openhand", "builtin", ""):
            raise GshoiError(f"the pre-fit of a {track.hand_model!r} track needs its hand: pass hand=...")
        hand = _openhand(track.side)
    kw = dict(prefit)
    iterations = int(kw.pop("iterations", 30))
    return fit_track(hand, track.keypoints, track, Smoothness(**kw), iterations)


def training_pairs(p: dict[str, Tensor]) -> dict[str, Tensor]:
    """What a conditional network trains on: ``x`` the joint corrections clean − noisy [N, F, 21, 3]
    (m), ``cond`` the noisy features [N, F, 21, A, C]."""
    return {"x": (p["joints"] - p["noisy"]).contiguous(), "cond": p["cond"]}
