"""Evaluate method tracks on a dataset split: per-sequence metrics, per-method means, a table.

``evaluate_dataset`` loads each sequence's GT track once, prepares what every method is
compared against (GT contact map, GT renders), then scores each requested track with
:func:`gshoi.eval.metrics.sequence_metrics`. A missing track is counted and skipped; a track that
fails (bad file, wrong length, another hand model) is recorded with its error and never
stops the run. The MuJoCo metrics come from an injected ``sim_fn`` so this module never
imports ``sim/`` (the CLI passes :func:`sim.evaluate.evaluate_track` in).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.data.dataset import Dataset, check_name
from gshoi.errors import GshoiError
from gshoi.eval.metrics import MetricConfig, prepare_reference, sequence_metrics
from gshoi.io import json_safe

__all__ = ["TABLE_COLUMNS", "evaluate_dataset", "markdown_table", "phase_table"]

log = logging.getLogger(__name__)

#: sim_fn(track, mesh_path, frames) -> {"sim_disp_mm": float, "success_6dir": float, "sim_all6": float}
SimFn = Callable[[Any, Path, str], dict]

TABLE_COLUMNS = (
    "pd_mean_mm",
    "pd_all_mm",
    "pd_max_mm",
    "mpjpe_mm",
    "contact_iou",
    "contact_f1",
    "contact_acc",
    "iv_cm3",
    "jitter",
    "psnr",
    "ssim",
)
SIM_COLUMNS = ("sim_disp_mm", "success_6dir", "sim_all6")

# Per-process caches: one HandGaussians per (num, seed, side), objects per (root, oid).
_HAND_GAUSSIANS: dict[tuple, Any] = {}
_OBJECTS: dict[tuple[str, str], tuple[Any, Any]] = {}


def hand_gaussians_for(side: str = "right", num: int = 4000, seed: int = 0):
    """The evaluation's HandGaussians on OpenHand, built once per process."""
    key = (side, int(num), int(seed))
    if key not in _HAND_GAUSSIANS:
        from gshoi.gaussians.hand import HandGaussians
        from gshoi.hand import OpenHand

        _HAND_GAUSSIANS[key] = HandGaussians(OpenHand(side=side), num=num, seed=seed)
    return _HAND_GAUSSIANS[key]


def _object(ds: Dataset, oid: str, need_gaussians: bool):
    key = (str(ds.root), oid)
    if key not in _OBJECTS:
        mesh = ds.object_mesh(oid)
        if not mesh.is_watertight:
            log.warning("object %s: mesh is not watertight; its SDF sign may be wrong", oid)
        _OBJECTS[key] = (mesh, ds.object_gaussians(oid) if need_gaussians else None)
        if len(_OBJECTS) > 64:
            _OBJECTS.pop(next(iter(_OBJECTS)))
    return _OBJECTS[key]


def _evaluate_sequence(
    root: str, sid: str, tracks: Sequence[str], cfg: MetricConfig, num: int, sim_fn, sim_frames
) -> dict[str, Any]:
    """{track name: metrics | {"missing": True} | {"error": msg}} for one sequence (never raises)."""
    t0 = time.perf_counter()
    out: dict[str, Any] = {}
    try:
        ds = Dataset.open(root)
        oid = ds.object_of(sid)
        mesh, gaussians = _object(ds, oid, cfg.render)
        gt = ds.load_track(sid, "gt")
        hg = hand_gaussians_for(gt.side, num)
        ref = prepare_reference(gt, mesh, gaussians, hg, cfg)
    except Exception as exc:  # a bad sequence is recorded, the run goes on
        log.warning("sequence %s: %s", sid, exc)
        return {"error": f"{type(exc).__name__}: {exc}", "time_s": time.perf_counter() - t0}
    for name in tracks:
        if not ds.has_track(sid, name):
            out[name] = {"missing": True}
            continue
        try:
            track = ds.load_track(sid, name)
            m = sequence_metrics(track, gt, mesh, gaussians, hg, config=cfg, reference=ref)
            if sim_fn is not None:
                sim = sim_fn(track, ds.object_dir(oid) / "mesh.obj", sim_frames)
                m.update({k: sim[k] for k in SIM_COLUMNS if k in sim})
            out[name] = m
        except Exception as exc:
            log.warning("sequence %s, track %s: %s", sid, name, exc)
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
    return {"object": oid, "tracks": out, "time_s": time.perf_counter() - t0}


def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)


def evaluate_dataset(
    data_dir: str | Path,
    split: str,
    tracks: Sequence[str],
    *,
    sim_fn: SimFn | None = None,
    sim_frames: str = "last",
    render: bool = True,
    config: MetricConfig | None = None,
    hand_gaussians: int = 4000,
    sequences: Sequence[str] | None = None,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Score ``tracks`` (names such as ``gt``, ``noisy``, ``j2gs``) on every sequence of ``split``.

    Returns the JSON-ready report: ``methods[name]`` holds ``mean`` (over the sequences it
    was evaluated on), ``evaluated``, ``missing``, ``failed`` and ``errors``;
    ``sequences[sid][name]`` the per-sequence metrics; ``parameters`` the metric settings.
    """
    ds = Dataset.open(data_dir)
    tracks = [check_name(t, "track name") for t in tracks]
    if not tracks:
        raise GshoiError("--tracks needs at least one track name (e.g. gt,noisy)")
    if workers < 1:
        raise GshoiError(f"--workers must be at least 1, got {workers}")
    cfg = MetricConfig(**{**(config.to_dict() if config else {}), "render": render})
    sids = list(sequences) if sequences is not None else ds.sequences(split)
    if not sids:
        raise GshoiError(f"{ds.root}: split {split!r} has no sequences")
    args = (str(ds.root), tracks, cfg, hand_gaussians, sim_fn, sim_frames)
    t0 = time.perf_counter()
    from tqdm import tqdm

    bar = tqdm(total=len(sids), desc=f"evaluate {split}", unit="seq", disable=not progress)
    results: dict[str, dict] = {}
    if workers == 1:
        for sid in sids:
            results[sid] = _evaluate_sequence(args[0], sid, *args[1:])
            bar.update()
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=_init_worker) as ex:
            futs = {sid: ex.submit(_evaluate_sequence, args[0], sid, *args[1:]) for sid in sids}
            for sid, fut in futs.items():
                results[sid] = fut.result()
                bar.update()
    bar.close()
    report = _summarise(ds, split, tracks, sids, results, cfg, hand_gaussians, sim_fn, sim_frames, t0)
    return json_safe(report)


def _summarise(ds, split, tracks, sids, results, cfg, num, sim_fn, sim_frames, t0) -> dict:
    methods: dict[str, dict] = {}
    for name in tracks:
        rows, missing, errors = [], [], {}
        for sid in sids:
            r = results[sid]
            entry = r.get("tracks", {}).get(name) if "tracks" in r else {"error": r["error"]}
            if entry.get("missing"):
                missing.append(sid)
            elif "error" in entry:
                errors[sid] = entry["error"]
            else:
                rows.append(entry)
        keys = sorted({k for r in rows for k in r})
        mean = {}
        for k in keys:
            vals = np.array([r.get(k, math.nan) for r in rows], dtype=np.float64)
            vals = vals[np.isfinite(vals)]
            mean[k] = float(vals.mean()) if len(vals) else math.nan
        methods[name] = {
            "mean": mean,
            **_phase_block(rows),
            "evaluated": len(rows),
            "missing": len(missing),
            "failed": len(errors),
            "missing_sequences": missing,
            "errors": errors,
        }
    times = [r["time_s"] for r in results.values() if "time_s" in r]
    return {
        "dataset": str(ds.root),
        "split": split,
        "tracks": list(tracks),
        "counts": {
            "sequences": len(sids),
            "sequences_failed": sum("error" in r for r in results.values()),
            "objects": len({r.get("object") for r in results.values() if "object" in r}),
        },
        "parameters": {
            **cfg.to_dict(),
            "hand_gaussians": num,
            "sim": sim_fn is not None,
            "sim_frames": sim_frames if sim_fn is not None else None,
            "pd": "pooled over all (frame, hand Gaussian) pairs; SDF to the GT mesh, negative inside",
            "iv": f"mean over {cfg.iv_frames} evenly spaced frames ending at the last, "
            f"pitch {cfg.iv_pitch_mm} mm",
            "jitter": "mean keypoint acceleration |second difference| x fps^2, m/s^2",
            "lpips": "not computed (needs pretrained weights, unavailable offline)",
        },
        "timing": {
            "total_s": time.perf_counter() - t0,
            "per_sequence_s": float(np.mean(times)) if times else None,
        },
        "methods": methods,
        "sequences": {sid: results[sid] for sid in sids},
    }


def _phase_block(rows: list[dict]) -> dict:
    """``{"phases": {phase: {"mpjpe_mm": mean over the sequences that have it, "sequences": n}}}``
    for the phases the GT tracks label (in PHASES order); nothing when none does."""
    from gshoi.data.track import PHASES

    block = {}
    for ph in PHASES:
        vals = [r[f"mpjpe_mm_{ph}"] for r in rows if math.isfinite(r.get(f"mpjpe_mm_{ph}", math.nan))]
        if vals:
            block[ph] = {"mpjpe_mm": float(np.mean(vals)), "sequences": len(vals)}
    return {"phases": block} if block else {}


def phase_table(report: dict) -> str:
    """Rows = methods, columns = the phases present: mean MPJPE (mm) over the frames of each phase
    (see :func:`gshoi.eval.metrics.mpjpe_per_phase`), with the whole sequence's; "" when no GT
    track labels phases."""
    from gshoi.data.track import PHASES

    methods = report["methods"]
    present = [ph for ph in PHASES if any(ph in m.get("phases", {}) for m in methods.values())]
    if not present:
        return ""
    head = ["track", "mpjpe_mm (all)", *(f"{ph} mm" for ph in present), "n (all)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in methods.items():
        whole = m["mean"].get("mpjpe_mm")
        cells = [name, "–" if whole is None or not math.isfinite(whole) else f"{whole:.2f}"]
        for ph in present:
            e = m.get("phases", {}).get(ph)
            cells.append("–" if e is None else f"{e['mpjpe_mm']:.2f}")
        lines.append("| " + " | ".join([*cells, str(m["evaluated"])]) + " |")
    return "MPJPE per phase (mm; the GT track's labels):\n\n" + "\n".join(lines) + "\n"


def markdown_table(report: dict, columns: Sequence[str] | None = None) -> str:
    """Rows = methods, columns = mean metrics (plus sim columns when present), and counts."""
    methods = report["methods"]
    if columns is None:
        present = {k for m in methods.values() for k in m["mean"]}
        columns = [*TABLE_COLUMNS, *(c for c in SIM_COLUMNS if c in present)]
    head = ["track", *columns, "n", "missing", "failed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in methods.items():
        cells = [name]
        for c in columns:
            v = m["mean"].get(c)
            cells.append("–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else _fmt(c, v))
        cells += [str(m["evaluated"]), str(m["missing"]), str(m["failed"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _fmt(col: str, v: float) -> str:
    if col in ("contact_iou", "contact_f1", "contact_acc", "ssim", "success_6dir", "sim_all6"):
        return f"{v:.3f}"
    return f"{v:.2f}"
