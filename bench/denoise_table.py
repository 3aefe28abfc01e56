"""The denoiser against its baselines on a benchmark split, stage by stage; prints ONE JSON object.

    python bench/denoise_table.py --data DIR [--split test] [--source noisy|tracker] \
        --checkpoint NAME=DIR [--checkpoint NAME=DIR ...] [--gain G] [--every K] \
        [--fit-shape track|joints] [--stride S] [--seeds K] [--no-push] [--close] [--out FILE.json]

``--every K`` takes every K-th sequence of the split in id order (ids are grouped by object, so
the subset spreads over the objects and families of a large split).

For every sequence of the split and the chosen noisy track (``noisy``: the paper's noise,
``tracker``: the tracker-like noise), it writes into the dataset (use a copy you may write to):

* ``lowpass_<NAME>_<source>``: a Gaussian low-pass (σ = 3 frames, end frames held) of the input
  keypoints, then the pose fit of the first checkpoint NAME (``gshoi.baselines.lowpass_baseline``),
  then GDP fast (the simplest baseline that does the same job);
* ``lowpassworld_<NAME>_<source>`` (objects that move): the same low-pass applied to the world
  keypoints, as a smoother that does not know the object's pose would, mapped back;
* ``fitonly_<NAME>_<source>``: that pose fit of the input keypoints themselves
  (``gshoi.baselines.fit_baseline``), then GDP (no network);
* ``<NAME>_<source>`` and ``<NAME>_<source>_gdp``: each checkpoint's denoiser before / after GDP;
* unless ``--no-push``, ``<NAME>_<source>_push`` and ``lowpass_<NAME>_<source>_push``: those GDP
  tracks after the hand push (``Denoiser.push_out``; the denoiser's default output is the
  first), the baseline pushed too so that the push is not credited to the network;
* with ``--close``, ``<NAME>_<source>_close``: the last of those tracks after contact closing
  (``Denoiser.close_contacts``, the denoiser's fitted track as the contact estimate);

and reports the mean MPJPE (mm) over the split of the input, of each baseline and, per
checkpoint, of the network's joints alone (before the fit), after the fit and after GDP, with
the checkpoint's inference settings. The physical metrics of the same tracks come from
``gshoi evaluate --tracks ...`` (docs/denoise.md lists the commands).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gshoi.versions import emit_report

log = logging.getLogger("bench.denoise_table")


def main() -> None:
    from tqdm import tqdm

    from gshoi.baselines import fit_baseline, lowpass_baseline
    from gshoi.data.dataset import Dataset, check_name
    from gshoi.denoiser import DenoiseConfig, Denoiser
    from gshoi.denoiser_config import FIT_SHAPES
    from gshoi.eval.metrics import mpjpe as _mpjpe

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--source", default="noisy")
    p.add_argument("--checkpoint", action="append", default=[], help="NAME=DIR (repeatable)")
    p.add_argument("--gain", type=float, default=None, help="DenoiseConfig.gain for every checkpoint")
    p.add_argument("--every", type=int, default=1, help="every K-th sequence of the split (id order)")
    p.add_argument(
        "--stride", type=int, default=None,
        help="DenoiseConfig.stride (frames between window starts) for every checkpoint; default W // 2",
    )  # fmt: skip
    p.add_argument(
        "--fit-shape",
        default="track",
        choices=FIT_SHAPES,
        help="DenoiseConfig.fit_shape for every checkpoint (and so for the baselines' fit)",
    )
    p.add_argument("--seeds", type=int, default=1, help="DenoiseConfig.seeds for every checkpoint")
    p.add_argument("--no-push", action="store_true", help="no hand-push rows (gshoi.gdp.push)")
    p.add_argument("--close", action="store_true", help="also a contact-closing row per checkpoint")
    p.add_argument("--out")
    p.add_argument(
        "--baselines-only",
        action="store_true",
        help="only the baseline rows (the checkpoints give their pose fit)",
    )
    a = p.parse_args()
    torch.set_num_threads(1)
    models = {}
    for spec in a.checkpoint:
        name, _, path = spec.partition("=")
        check_name(name, "--checkpoint NAME")
        # push off inside the call: the table pushes the GDP track itself, for its own row
        cfg = DenoiseConfig(gain=a.gain, fit_shape=a.fit_shape, stride=a.stride, seeds=a.seeds, push=False)
        models[name] = Denoiser(path or None, config=cfg)
    ds = Dataset.open(a.data)
    sids = ds.sequences(a.split, every=a.every)
    base = next(iter(models.values()), None) or Denoiser()
    fit_tag = next(iter(models), "default")  # the baselines use the first checkpoint's pose fit
    rows: dict[str, list[float]] = {}
    counts: dict[str, int] = {}  # contact closing's finger counts over the split (--close)
    pushes: dict[str, int] = {}  # the hand push's frame counts over the split
    t0 = time.perf_counter()
    for sid in tqdm(sids, desc=f"{a.split}/{a.source}", unit="seq"):
        track = ds.load_track(sid, a.source)
        gt = np.asarray(ds.load_track(sid, "gt").keypoints, dtype=np.float64)
        g = ds.object_gaussians(ds.object_of(sid))
        rows.setdefault("input", []).append(_mpjpe(track.keypoints, gt))
        # edges held ("nearest"), as this table has always been run
        lp = lowpass_baseline(track, base.fit, 3.0, edges="nearest")
        baselines = [("lowpass", lp), ("fitonly", fit_baseline(track, base.fit))]
        if not track.static:  # a moving object: the smoother that does not know its pose too
            lpw = lowpass_baseline(track, base.fit, 3.0, edges="nearest", frame="world")
            baselines.insert(1, ("lowpassworld", lpw))
        for name, fitted in baselines:
            out = base.depenetrate(fitted, g)[0]
            ds.save_track(sid, f"{name}_{fit_tag}_{a.source}", out)
            rows.setdefault(f"{name} + fit", []).append(_mpjpe(fitted.keypoints, gt))
            rows.setdefault(f"{name} + fit + GDP", []).append(_mpjpe(out.keypoints, gt))
            if name == "lowpass" and not a.no_push:
                pushed = base.push_out(out, g)[0]
                ds.save_track(sid, f"{name}_{fit_tag}_{a.source}_push", pushed)
                rows.setdefault(f"{name} + fit + GDP + push", []).append(_mpjpe(pushed.keypoints, gt))
        for name, den in models.items() if not a.baselines_only else ():
            res = den(track, g)
            ds.save_track(sid, f"{name}_{a.source}", res.diffused)
            ds.save_track(sid, f"{name}_{a.source}_gdp", res.track)
            rows.setdefault(f"{name}: network joints", []).append(_mpjpe(res.joints, gt))
            rows.setdefault(f"{name}: + fit", []).append(_mpjpe(res.diffused.keypoints, gt))
            rows.setdefault(f"{name}: + fit + GDP", []).append(_mpjpe(res.track.keypoints, gt))
            last = res.track
            if not a.no_push:
                last, pst = den.push_out(res.track, g)
                ds.save_track(sid, f"{name}_{a.source}_push", last)
                rows.setdefault(f"{name}: + fit + GDP + push", []).append(_mpjpe(last.keypoints, gt))
                for k in ("frames", "frames_pushed", "frames_held"):
                    pushes[k] = pushes.get(k, 0) + int(pst[k])
            if a.close:
                closed, cst = den.close_contacts(last, res.diffused, g)
                ds.save_track(sid, f"{name}_{a.source}_close", closed)
                rows.setdefault(f"{name}: + fit + GDP{'' if a.no_push else ' + push'} + closing", []).append(
                    _mpjpe(closed.keypoints, gt)
                )
                stopped = {f"stopped_by_{w}": n for w, n in cst["stopped_by"].items()}
                for k, v in {"candidates": cst["candidates"], "closed": cst["closed"], **stopped}.items():
                    counts[k] = counts.get(k, 0) + int(v)
    result = {
        "benchmark": "denoiser stages against baselines (MPJPE mm, mean over sequences)",
        "data": a.data, "split": a.split, "source": a.source, "sequences": len(sids), "every": a.every,
        "mpjpe_mm": {k: round(float(np.mean(v)), 3) for k, v in rows.items()},
        "models": {n: d.describe() for n, d in models.items()},
        **({"push_frames": pushes} if pushes else {}),
        **({"closing_fingers": counts} if a.close else {}),
        "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip
    emit_report(result, a.out)


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
