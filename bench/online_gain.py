"""Choose the online denoiser's gain on a checkpoint's validation tracks; prints ONE JSON object.

    python bench/online_gain.py --data DIR [--checkpoint DIR|shipped:anchor] [--source tracker] \
        [--write] [--out FILE.json]

:class:`gshoi.online.OnlineDenoiser` adds ``gain`` × the network's correction to each frame. A
network trained on stronger noise than it meets over-corrects, and a gain below 1 takes back
part of it. This runs each validation track (the checkpoint's ``val_sequences``: sequences of
the train split on held-out objects, never the test split) frame by frame through the online
denoiser and then the teleop loop's streaming IK, as ``gshoi teleop --denoise online`` does,
for gains 0 (the IK alone), 0.1, …, 1, and reports the mean MPJPE (mm) and jitter (m/s²) of
each. ``--write`` stores the best gain in the checkpoint's ``config.json``
(``inference.online_gain``, with ``online_gain_chosen_on`` saying how), where the online
denoiser reads its default.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

GAINS = tuple(round(0.1 * k, 1) for k in range(11))


def main() -> None:
    from teleop_online import ik_keypoints, tracker_keypoints
    from tqdm import tqdm

    from gshoi.data.dataset import Dataset
    from gshoi.denoiser import resolve_checkpoint
    from gshoi.errors import GshoiError
    from gshoi.eval.metrics import jitter, mpjpe
    from gshoi.online import OnlineDenoiser
    from gshoi.versions import with_versions

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--source", default="tracker")
    p.add_argument("--write", action="store_true", help="store the best gain in the checkpoint's config")
    p.add_argument("--out")
    a = p.parse_args()
    torch.set_num_threads(1)
    t_all = time.perf_counter()
    ds = Dataset.open(a.data)
    path = resolve_checkpoint(a.checkpoint, "anchor")
    cfg_path = Path(path) / "config.json"
    cfg = json.loads(cfg_path.read_text())
    sids = (cfg.get("representation", {}).get("pairs") or {}).get("val_sequences") or []
    if not sids:
        raise GshoiError(f"{cfg_path} names no validation sequences (representation.pairs.val_sequences)")
    rows = {g: {"mpjpe_mm": [], "jitter_mps2": []} for g in GAINS}
    for sid in tqdm(sids, desc="online gain (val)", unit="seq"):
        track = ds.load_track(sid, a.source)
        gt = np.asarray(ds.load_track(sid, "gt").keypoints, dtype=np.float64)
        kp = tracker_keypoints(track)
        live = OnlineDenoiser(ds.object_gaussians(ds.object_of(sid)), path, gain=1.0)
        delta = live.run(kp) - kp
        for g in GAINS:
            out = ik_keypoints(kp + g * delta, track.side)
            rows[g]["mpjpe_mm"].append(mpjpe(out, gt))
            rows[g]["jitter_mps2"].append(jitter(out, float(track.fps)))
    table = {str(g): {k: round(float(np.mean(v)), 3) for k, v in r.items()} for g, r in rows.items()}
    best = min(GAINS, key=lambda g: table[str(g)]["mpjpe_mm"])
    result = {
        "benchmark": "online denoiser gain on the checkpoint's validation tracks (online → streaming IK)",
        "checkpoint": str(path), "data": a.data, "source": a.source, "sequences": len(sids),
        "gains": table, "best_gain": best, "written": bool(a.write),
        "seconds": round(time.perf_counter() - t_all, 1),
    }  # fmt: skip
    if a.write:
        cfg.setdefault("inference", {})["online_gain"] = best
        cfg["inference"]["online_gain_chosen_on"] = (
            f"the checkpoint's {len(sids)} validation sequences ({a.source} noise), gains 0-1 by 0.1, "
            "online denoiser then streaming IK (bench/online_gain.py)"
        )
        cfg_path.write_text(json.dumps(cfg, indent=1) + "\n")
    text = json.dumps(with_versions(result), indent=1)
    if a.out:
        Path(a.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
