"""How the grip's squeeze mode (``hand.squeeze``, sim/squeeze.py) changes the six-direction hold
of tracks in a benchmark split; prints ONE JSON object.

    python bench/squeeze_modes.py --data DIR --tracks gt,anchor_tracker_gdp [--split test] [--every 4]

For every ``--every``-th sequence of the split (id order) and each named track
(``sequences/<sid>/<name>.npz``, e.g. written by ``bench/denoise_table.py``), the last frame runs
:func:`sim.stability.six_direction_test` (settle criterion, stopping once all six cannot hold)
under ``flexion`` and under ``contact``; reports the share of sequences holding all six.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--tracks", default="gt", help="comma-separated track names")
    p.add_argument("--split", default="test")
    p.add_argument("--every", type=int, default=1, help="every K-th sequence of the split (id order)")
    a = p.parse_args()

    import numpy as np
    import torch
    from tqdm import tqdm

    from gshoi.data.dataset import Dataset
    from gshoi.hand import OpenHand
    from gshoi.versions import with_versions
    from sim.config import load_config
    from sim.grasp_filter import six_direction_filter
    from sim.squeeze import SQUEEZE_MODES

    torch.set_num_threads(1)
    ds = Dataset.open(a.data)
    tracks = [t for t in a.tracks.split(",") if t]
    hand = OpenHand(side="right")
    sids = ds.sequences(a.split, every=a.every)
    held: dict[str, dict[str, list[float]]] = {m: {t: [] for t in tracks} for m in SQUEEZE_MODES}
    t0 = time.perf_counter()
    filters: dict[tuple[str, str], object] = {}
    for sid in tqdm(sids, desc=a.split, unit="seq"):
        oid = ds.object_of(sid)
        if not any(k[0] == oid for k in filters):
            filters.clear()  # ids are grouped by object: keep one object's scenes
        for mode in SQUEEZE_MODES:
            if (oid, mode) not in filters:
                cfg = load_config(overrides={"hand": {"squeeze": mode}})
                filters[(oid, mode)] = six_direction_filter(ds.object_mesh(oid), hand, config=cfg)
            for t in tracks:
                held[mode][t].append(float(filters[(oid, mode)](ds.load_track(sid, t))["success"]))
    out = {
        "benchmark": "share of sequences holding all six directions at the last frame, per squeeze mode",
        "data": a.data, "split": a.split, "every": a.every, "sequences": len(sids),
        "all6": {m: {t: round(float(np.mean(v)), 3) for t, v in d.items()} for m, d in held.items()},
        "seconds": round(time.perf_counter() - t0, 1),
    }  # fmt: skip
    print(json.dumps(with_versions(out), indent=1))


if __name__ == "__main__":
    logging.basicConfig(level=logging.WARNING)
    main()
