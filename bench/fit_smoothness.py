"""The pose fit's smoothness on a benchmark dataset: choose weights on a split, write baselines.

    python bench/fit_smoothness.py tune --data DIR [--split train] [--out FILE.json]
    python bench/fit_smoothness.py baselines --data COPY [--split test] [--source noisy]

``tune`` runs the shipped denoiser's steps 1–3 once per sequence (the network joints do not
depend on the fit), then fits them as ``Denoiser.fit`` does (warm start from the input
track, 30 iterations) with the legacy term, no smoothness and a grid of metric
``Smoothness`` settings, and prints / writes the mean MPJPE (mm) and keypoint jitter (m/s²)
over the split for each, with the GT motion's own jitter. Use it on a TRAIN split only.

``baselines`` writes, into a dataset directory (use a copy), per sequence of the split:
``lowpass_legacy_<source>`` / ``lowpass_metric_<source>`` (a Gaussian low-pass, σ = 3
frames, of the input keypoints, then the denoiser's pose fit with the legacy / metric
smoothness, then GDP fast) and ``fitonly_metric_<source>`` (the metric fit of the input
keypoints themselves, then GDP): the rows that ``gshoi evaluate`` compares with the denoiser.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("bench.fit_smoothness")

#: The metric grid: a first pass per weight (order 1 and 2), then the region it pointed to.
GRID = [
    *[(o, t, 1.0, 1.0) for o in (1, 2) for t in (0.3, 1, 3, 10, 30, 100)],
    *[(o, 30.0, r, 1.0) for o in (1, 2) for r in (0.3, 1, 3, 10, 30)],
    *[(o, 30.0, 10.0, f) for o in (1, 2) for f in (0.1, 0.3, 1, 3, 10)],
    *[(2, t, r, f) for f, t, r in itertools.product((10, 30, 100), (3, 10, 30, 100), (3, 10, 30))],
]


def lowpass(keypoints: np.ndarray, sigma: float = 3.0) -> np.ndarray:
    """keypoints: [F, 21, 3] → Gaussian low-pass over frames (σ in frames, edges held)."""
    from gshoi.baselines import lowpass_keypoints

    return lowpass_keypoints(keypoints, sigma, edges="nearest")


def _metrics(kp: np.ndarray, gt: np.ndarray, fps: float) -> tuple[float, float]:
    """MPJPE (mm) and jitter (m/s²) of keypoints [F, 21, 3] against GT [F, 21, 3]."""
    mpjpe = float(np.linalg.norm(kp - gt, axis=-1).mean() * 1e3)
    jitter = float(np.linalg.norm(kp[2:] - 2 * kp[1:-1] + kp[:-2], axis=-1).mean() * fps**2)
    return mpjpe, jitter


def tune(data: str, split: str, out: str | None) -> dict:
    from gshoi.data.dataset import Dataset
    from gshoi.denoiser import Denoiser
    from gshoi.hand.fit import Smoothness

    ds = Dataset.open(data)
    den = Denoiser()
    seqs = []
    for sid in ds.sequences(split):
        track, gt = ds.load_track(sid, "noisy"), ds.load_track(sid, "gt")
        gen = torch.Generator().manual_seed(den.config.seed)
        gaussians = ds.object_gaussians(ds.object_of(sid))
        joints, _ = den.denoise_joints(torch.as_tensor(track.keypoints), gaussians, generator=gen)
        seqs.append((track, joints, np.asarray(gt.keypoints, dtype=np.float64)))
        log.info("network joints of %s", sid)

    def score(smooth) -> tuple[float, float]:
        rows = []
        for track, joints, gt in seqs:
            kp = np.asarray(den.fit(joints, track, smooth).keypoints, dtype=np.float64)
            rows.append(_metrics(kp, gt, track.fps))
        return tuple(float(v) for v in np.mean(rows, 0))

    result: dict = {"data": data, "split": split, "sequences": len(seqs), "rows": []}
    result["gt_jitter_mps2"] = float(np.mean([_metrics(gt, gt, t.fps)[1] for t, _, gt in seqs]))
    for name, smooth in (("legacy 0.3", Smoothness.legacy(0.3)), ("none", Smoothness())):
        m, j = score(smooth)
        result["rows"].append({"setting": name, "mpjpe_mm": m, "jitter_mps2": j})
        log.info("%-36s MPJPE %.2f mm, jitter %.2f m/s²", name, m, j)
    for order, t, r, f in GRID:
        m, j = score(Smoothness(trans=t, rot=r, fingers=f, order=order))
        row = {"order": order, "trans": t, "rot": r, "fingers": f, "mpjpe_mm": m, "jitter_mps2": j}
        result["rows"].append(row)
        log.info("order %d trans %g rot %g fingers %g: MPJPE %.2f mm, jitter %.2f m/s²", order, t, r, f, m, j)
    if out:
        Path(out).write_text(json.dumps(result, indent=1) + "\n")
    return result


def baselines(data: str, split: str, source: str) -> None:
    from gshoi.data.dataset import Dataset
    from gshoi.denoiser import Denoiser

    ds = Dataset.open(data)
    den = Denoiser()
    for sid in ds.sequences(split):
        track = ds.load_track(sid, source)
        gaussians = ds.object_gaussians(ds.object_of(sid))
        lp = torch.as_tensor(lowpass(track.keypoints)).float()
        for mode in ("legacy", "metric"):
            d = den.with_config(fit_smoothness=mode)
            ds.save_track(sid, f"lowpass_{mode}_{source}", d.depenetrate(d.fit(lp, track), gaussians)[0])
        fit = den.fit(torch.as_tensor(track.keypoints).float(), track)
        ds.save_track(sid, f"fitonly_metric_{source}", den.depenetrate(fit, gaussians)[0])
        log.info("baselines of %s written", sid)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("command", choices=("tune", "baselines"))
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default=None, help="default: train for tune, test for baselines")
    ap.add_argument("--source", default="noisy")
    ap.add_argument("--out")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    torch.set_num_threads(a.threads)
    t = time.perf_counter()
    if a.command == "tune":
        tune(a.data, a.split or "train", a.out)
    else:
        baselines(a.data, a.split or "test", a.source)
    log.info("%.0f s", time.perf_counter() - t)


if __name__ == "__main__":
    main()
