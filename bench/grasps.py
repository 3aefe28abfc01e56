"""Grasp synthesis benchmark: per family and kind, kept/attempted, penetration, contacts, timing.

    .venv/bin/python bench/grasps.py --families can,box,torus,book --n 4 [--no-filter]

Prints one JSON object. With the filter (default) every kept sequence passed the MuJoCo
six-direction test on its last frame; ``pen_all_frames_mm`` is recomputed over all frames.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from gshoi.versions import with_versions

# Run as a script, bench/ is first on sys.path and bench/sim.py would shadow the sim package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--families", default="can,box,torus,book")
    ap.add_argument("--n", type=int, default=4, help="grasps per object")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--object-seed", type=int, default=0)
    ap.add_argument("--no-filter", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    from gshoi.data.families import make_object
    from gshoi.data.grasps import synthesize_grasps, track_penetration_mm
    from gshoi.hand import OpenHand

    hand = OpenHand()
    report: dict = {"command": "bench/grasps.py", "args": vars(args), "families": {}}
    total_t, total_kept, total_att = 0.0, 0, 0
    for fam in args.families.split(","):
        mesh = make_object(fam, args.object_seed)
        accept = None
        if not args.no_filter:
            from sim.grasp_filter import six_direction_filter

            accept = six_direction_filter(mesh, hand)
        t0 = time.perf_counter()
        out = synthesize_grasps(hand, mesh, args.n, seed=args.seed, accept=accept, object_id=fam)
        dt = time.perf_counter() - t0
        attempts = max([g.stats["attempts"] for g in out], default=0)
        pens = [float(track_penetration_mm(hand, mesh, g.track).max()) for g in out]
        report["families"][fam] = {
            "kept": len(out),
            "attempts_to_last_kept": attempts,
            "kinds": [g.kind for g in out],
            "contact_fingers": [g.stats["contact_fingers"] for g in out],
            "pen_all_frames_mm": [round(p, 3) for p in pens],
            "six_dir": [None if g.stats["filter"] is None else g.stats["filter"]["directions"] for g in out],
            "time_s": round(dt, 2),
            "s_per_kept": round(dt / max(len(out), 1), 2),
        }
        total_t += dt
        total_kept += len(out)
        total_att += attempts
    report["total"] = {
        "kept": total_kept,
        "time_s": round(total_t, 2),
        "s_per_kept": round(total_t / max(total_kept, 1), 2),
        "max_pen_mm": float(
            np.max([p for f in report["families"].values() for p in f["pen_all_frames_mm"]] or [0.0])
        ),
    }
    print(json.dumps(with_versions(report)))


if __name__ == "__main__":
    main()
