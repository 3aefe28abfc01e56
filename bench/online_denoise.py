"""The live (causal) denoiser against causal filters on a benchmark split; prints ONE JSON object.

    python bench/online_denoise.py --data DIR [--split test] [--source tracker] \
        [--checkpoint DIR|shipped:anchor] [--out FILE.json]

Every method sees each sequence frame by frame, only the current and past frames, as the
teleop loop's online mode does: the input itself, the One Euro filter with the teleop defaults
(:class:`hardware.teleop.oneeuro.HandOneEuro`, min cutoff 0.5 Hz, β 5 wrist / 1 fingers), a
first-order exponential low-pass (α = 0.5) and :class:`gshoi.online.OnlineDenoiser`. Reported
per method: mean MPJPE (mm) against GT over the split, mean keypoint jitter (m/s²), and for the
denoiser its per-frame time (ms, 1 thread).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    from tqdm import tqdm

    from gshoi.data.dataset import Dataset
    from gshoi.eval.metrics import jitter, mpjpe
    from gshoi.online import OnlineDenoiser
    from gshoi.versions import emit_report
    from hardware.teleop.config import TeleopConfig
    from hardware.teleop.oneeuro import HandOneEuro

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--source", default="tracker")
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--out")
    a = p.parse_args()
    torch.set_num_threads(1)
    ds = Dataset.open(a.data)
    c = TeleopConfig()
    rows: dict[str, dict[str, list[float]]] = {}
    per_frame: list[float] = []
    gt_jitter: list[float] = []
    live = None
    t_all = time.perf_counter()
    for sid in tqdm(ds.sequences(a.split), desc=f"online {a.split}/{a.source}", unit="seq"):
        track = ds.load_track(sid, a.source)
        gt = np.asarray(ds.load_track(sid, "gt").keypoints, dtype=np.float64)
        kp = np.asarray(track.keypoints, dtype=np.float64)
        fps = float(track.fps)
        gt_jitter.append(jitter(gt, fps))
        g = ds.object_gaussians(ds.object_of(sid))
        live = OnlineDenoiser(g, a.checkpoint)
        one = HandOneEuro(
            c.oneeuro_min_cutoff, c.oneeuro_beta_wrist, c.oneeuro_beta_fingers, c.oneeuro_d_cutoff
        )
        ema, outs = None, {"input": kp, "one euro": [], "exponential (α 0.5)": [], "online denoiser": []}
        for i, f in enumerate(kp):
            outs["one euro"].append(one(f, i / fps))
            ema = f if ema is None else 0.5 * f + 0.5 * ema
            outs["exponential (α 0.5)"].append(ema)
            t = time.perf_counter()
            outs["online denoiser"].append(live.step(f))
            per_frame.append(time.perf_counter() - t)
        for name, out in outs.items():
            out = np.asarray(out)
            r = rows.setdefault(name, {"mpjpe_mm": [], "jitter_mps2": []})
            r["mpjpe_mm"].append(mpjpe(out, gt))
            r["jitter_mps2"].append(jitter(out, fps))
    pf = np.asarray(per_frame[len(per_frame) // 10 :])  # the first tenth warms up
    result = {
        "benchmark": "causal frame-by-frame denoising against causal filters",
        "data": a.data, "split": a.split, "source": a.source, "sequences": len(ds.sequences(a.split)),
        "checkpoint": str(live.checkpoint) if live else None,
        "methods": {k: {m: round(float(np.mean(v)), 3) for m, v in r.items()} for k, r in rows.items()},
        "gt_jitter_mps2": round(float(np.mean(gt_jitter)), 3),
        "online_ms_per_frame_p50": round(float(np.median(pf)) * 1e3, 3),
        "online_ms_per_frame_p99": round(float(np.percentile(pf, 99)) * 1e3, 3),
        "threads": 1, "seconds": round(time.perf_counter() - t_all, 1),
    }  # fmt: skip
    emit_report(result, a.out)


if __name__ == "__main__":
    main()
