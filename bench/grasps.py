"""Grasp synthesis benchmark (issue 14): acceptance, throughput, kinds, object motion, GT penetration.

    .venv/bin/python bench/grasps.py [--families all|F,F,...] [--instances 1] [--n 3] [--workers 2]
                                     [--seed 0] [--squeeze contact|flexion] [--out FILE.json]
    .venv/bin/python bench/grasps.py --synth v1 --families can,box,torus,book --n 4 [--no-filter]

Prints one JSON object (and writes it to ``--out``).

``--synth sim`` (default) runs :func:`sim.synth.synthesize.synthesize_sim_grasps` on every
(family, instance) object as ``gshoi dataset make`` would (object seed = instance index for
dataset seed 0, grasp seed ``derive_seed(seed, oid, 'grasps')``, the builder's kind rotation
:func:`gshoi.data.build.object_kinds`), one object per worker process like ``--workers W``:

- ``accept_rate``: accepted / candidates that reached the simulator (attempts whose outcome is
  not ``no_pair`` or ``place``); ``accept_rate_all``: accepted / all attempts;
- ``accepted_per_s``: accepted sequences / wall time of the synthesis over the workers;
- ``per_family`` / ``per_kind``: accepted, attempts, simulated, rates, outcome counts
  (``per_kind`` also the kind's share of the accepted);
- ``motion``: per accepted sequence the object's largest displacement ``max_f |t_f - t_0|``
  of ``object_trans`` and the fraction that moves ≥ 5 cm;
- ``pd_mean_mm``: the GT's skin penetration as ``gshoi evaluate`` measures it
  (:func:`gshoi.eval.metrics.penetration_depth` of the evaluation's hand Gaussians,
  :func:`gshoi.eval.dataset.hand_gaussians_for`), pooled per sequence, then averaged over
  sequences; ``pd_max_mm`` the deepest pair.

Attempt outcomes are counted in each worker by wrapping ``SimGrasper.attempt`` (the
synthesiser's own ``stats['outcomes']`` exists only when an object yields a sequence); where
an object did yield, the two counts are checked equal.

``--synth v1`` is the older benchmark of :func:`gshoi.data.grasps.synthesize_grasps` with the
six-direction filter (``--no-filter``: none).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

# Run as a script, bench/ is first on sys.path and bench/sim.py would shadow the sim package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gshoi.versions import with_versions

NOT_SIMULATED = ("no_pair", "place")
MOVE_MM = 50.0


# ------------------------------------------------------------------------------------------- sim (v2)
def _init_worker() -> None:
    import torch

    torch.set_num_threads(1)
    logging.basicConfig(level=logging.ERROR)


def _one_object(job: dict) -> dict:
    """Synthesise one object's sequences; every attempt's (kind, outcome) and the sequences."""
    from gshoi.data.families import make_object
    from gshoi.hand import OpenHand
    from sim.synth import synthesize as ss

    attempts: list[tuple[str, str]] = []
    real = ss.SimGrasper.attempt

    def counting(self, kind, rng, **kw):
        res = real(self, kind, rng, **kw)
        attempts.append((kind, res[1]))
        return res

    ss.SimGrasper.attempt = counting
    try:
        from sim.config import load_config

        hand = OpenHand(side="right")
        mesh = make_object(job["family"], job["object_seed"])
        config = load_config(overrides={"hand": {"squeeze": job["squeeze"]}})
        t0 = time.perf_counter()
        seqs = ss.synthesize_sim_grasps(hand, mesh, job["n"], seed=job["seed"], kinds=job["kinds"],
                                        object_id=job["oid"], config=config)  # fmt: skip
        dt = time.perf_counter() - t0
    finally:
        ss.SimGrasper.attempt = real
    counted = Counter(f"{k}:{o}" for k, o in attempts)
    if seqs and "outcomes" in seqs[0].stats and dict(counted) != dict(seqs[0].stats["outcomes"]):
        raise RuntimeError(f"{job['oid']}: counted outcomes {dict(counted)} != the synthesiser's")
    return {**job, "attempts": attempts, "time_s": dt, "tracks": [s.track for s in seqs],
            "kinds_accepted": [s.kind for s in seqs]}  # fmt: skip


def _tally(rows: list[tuple[str, str]], n_accepted_total: int | None = None) -> dict:
    """accepted / attempts / simulated / rates / outcome counts of (kind, outcome) attempts."""
    out = Counter(o for _, o in rows)
    acc = out.get("accepted", 0)
    sim = sum(v for o, v in out.items() if o not in NOT_SIMULATED)
    d = {
        "accepted": acc,
        "attempts": len(rows),
        "simulated": sim,
        "rate": round(acc / sim, 4) if sim else None,
        "rate_all": round(acc / len(rows), 4) if rows else None,
        "outcomes": dict(sorted(out.items())),
    }
    if n_accepted_total is not None:
        d["share_of_accepted"] = round(acc / n_accepted_total, 4) if n_accepted_total else None
    return d


def _gt_penetration(results: list[dict]) -> list[dict]:
    """Per accepted sequence: pd (evaluation's hand Gaussians against the mesh) and object motion."""
    from gshoi.data.build import object_moved_mm
    from gshoi.data.families import make_object
    from gshoi.eval.dataset import hand_gaussians_for
    from gshoi.eval.metrics import hand_points, penetration_depth
    from gshoi.mesh import signed_distance

    hg = hand_gaussians_for("right")
    per_seq = []
    for r in results:
        if not r["tracks"]:
            continue
        mesh = make_object(r["family"], r["object_seed"])
        V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        for track, kind in zip(r["tracks"], r["kinds_accepted"], strict=True):
            pts = hand_points(track, hg)
            sdf = signed_distance(pts.reshape(-1, 3), V, F).reshape(pts.shape[:2])
            pd = penetration_depth(sdf)
            per_seq.append({"oid": r["oid"], "family": r["family"], "kind": kind, "frames": len(track),
                            "moved_mm": object_moved_mm(track), **pd})  # fmt: skip
    return per_seq


def main_sim(args: argparse.Namespace) -> dict:
    import multiprocessing as mp

    from gshoi.data.build import derive_seed, object_kinds
    from gshoi.data.families import FAMILIES, object_id

    fams = list(FAMILIES) if args.families == "all" else [f for f in args.families.split(",") if f]
    bad = [f for f in fams if f not in FAMILIES]
    if bad:
        raise SystemExit(f"unknown families {bad}; choose from {sorted(FAMILIES)}")
    jobs = []
    for f in fams:
        for i in range(args.instances):
            oid = object_id(f, i)
            kinds = object_kinds({"synth": "sim", "grasp_kinds": None}, len(jobs))
            seed = derive_seed(args.seed, oid, "grasps")
            job = {"family": f, "object_seed": i, "oid": oid, "n": args.n, "seed": seed, "kinds": kinds,
                   "squeeze": args.squeeze}  # fmt: skip
            jobs.append(job)
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    t0 = time.perf_counter()
    if args.workers == 1:
        _init_worker()
        results = [_one_object(j) for j in jobs]
    else:
        ctx = mp.get_context(method)
        with ProcessPoolExecutor(args.workers, mp_context=ctx, initializer=_init_worker) as ex:
            results = list(ex.map(_one_object, jobs))
    wall = time.perf_counter() - t0
    t1 = time.perf_counter()
    per_seq = _gt_penetration(results)
    t_pd = time.perf_counter() - t1

    every = [(k, o) for r in results for k, o in r["attempts"]]
    total = _tally(every)
    n_acc = total["accepted"]
    per_family = {
        f: _tally([(k, o) for r in results if r["family"] == f for k, o in r["attempts"]]) for f in fams
    }
    for f in fams:
        per_family[f]["time_s"] = round(sum(r["time_s"] for r in results if r["family"] == f), 2)
    kinds = list(dict.fromkeys(k for k, _ in every))
    per_kind = {k: _tally([(kk, o) for kk, o in every if kk == k], n_acc) for k in kinds}
    moved = np.array([s["moved_mm"] for s in per_seq])
    times = [r["time_s"] for r in results]
    pd_mean = np.array([s["pd_mean_mm"] for s in per_seq])
    return {
        "command": "bench/grasps.py " + " ".join(sys.argv[1:]),
        "synth": "sim",
        "args": vars(args),
        "objects": len(jobs),
        "sequences_requested": len(jobs) * args.n,
        "accepted": n_acc,
        "attempts": total["attempts"],
        "simulated": total["simulated"],
        "accept_rate": total["rate"],
        "accept_rate_all": total["rate_all"],
        "outcomes": total["outcomes"],
        "wall_s": round(wall, 2),
        "workers": args.workers,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "accepted_per_s": round(n_acc / wall, 4) if wall > 0 else None,
        "object_time_s": {"mean": round(float(np.mean(times)), 2), "max": round(float(np.max(times)), 2)},
        "per_family": per_family,
        "per_kind": per_kind,
        "motion": {
            "moved_5cm_fraction": round(float((moved >= MOVE_MM).mean()), 4) if len(moved) else None,
            "moved_mm_min": round(float(moved.min()), 2) if len(moved) else None,
            "moved_mm_median": round(float(np.median(moved)), 2) if len(moved) else None,
            "moved_mm_max": round(float(moved.max()), 2) if len(moved) else None,
        },
        "pd_mean_mm": round(float(pd_mean.mean()), 4) if len(pd_mean) else None,
        "pd_mean_mm_max_sequence": round(float(pd_mean.max()), 4) if len(pd_mean) else None,
        "pd_max_mm": round(float(max(s["pd_max_mm"] for s in per_seq)), 4) if per_seq else None,
        "pd_rule": "per sequence penetration_depth (gshoi.eval.metrics) of hand_gaussians_for('right') "
        "centres against the object mesh, pooled over frames; then the mean over sequences",
        "pd_time_s": round(t_pd, 2),
        "frames": sorted({s["frames"] for s in per_seq}),
    }


# -------------------------------------------------------------------------------------------- v1
def main_v1(args: argparse.Namespace) -> dict:
    from gshoi.data.families import make_object
    from gshoi.data.grasps import synthesize_grasps, track_penetration_mm
    from gshoi.hand import OpenHand

    hand = OpenHand()
    fams = "can,box,torus,book" if args.families == "all" else args.families
    report: dict = {"command": "bench/grasps.py", "synth": "v1", "args": vars(args), "families": {}}
    total_t, total_kept, total_att = 0.0, 0, 0
    for fam in fams.split(","):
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
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--synth", choices=("sim", "v1"), default="sim")
    ap.add_argument("--families", default="all", help="'all' or comma-separated family names")
    ap.add_argument("--instances", type=int, default=1, help="sim: objects per family (seeds 0..N-1)")
    ap.add_argument("--n", type=int, default=3, help="sequences requested per object")
    ap.add_argument("--workers", type=int, default=2, help="sim: worker processes (one object each)")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed of the grasp seeds (v1: the seed)")
    ap.add_argument("--object-seed", type=int, default=0, help="v1: the object seed")
    ap.add_argument("--no-filter", action="store_true", help="v1: no six-direction filter")
    ap.add_argument("--squeeze", choices=("contact", "flexion"), default="contact",
                    help="sim: the grip's squeeze (hand.squeeze, sim/squeeze.py)")  # fmt: skip
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR if args.synth == "sim" else logging.WARNING)
    report = with_versions(main_sim(args) if args.synth == "sim" else main_v1(args))
    text = json.dumps(report)
    if args.out:
        from gshoi.io import atomic_write

        atomic_write(Path(args.out), text)
    print(text)


if __name__ == "__main__":
    main()
