"""Choose a denoiser's gain on a checkpoint's validation tracks; prints ONE JSON object.

    python bench/online_gain.py --data DIR [--checkpoint DIR|shipped:anchor] [--source tracker] \
        [--write] [--out FILE.json]
    python bench/online_gain.py --window --data DIR [--checkpoint ...] [--source noisy,tracker] [--write]

:class:`gshoi.online.OnlineDenoiser` adds ``gain`` × the network's correction to each frame. A
network trained on stronger noise than it meets over-corrects, and a gain below 1 takes back
part of it. This runs each validation track (the checkpoint's ``val_sequences``: sequences of
the train split on held-out objects, never the test split) frame by frame through the online
denoiser and then the teleop loop's streaming IK, as ``gshoi teleop --denoise online`` does,
for gains 0 (the IK alone), 0.1, …, 1, and reports the mean MPJPE (mm) and jitter (m/s²) of
each. ``--write`` stores the best gain in the checkpoint's ``config.json``
(``inference.online_gain``, with ``online_gain_chosen_on`` saying how), where the online
denoiser reads its default.

``--window``: the same for the window denoiser (:class:`gshoi.denoiser.Denoiser`, GDP off; one
network pass per track, the decode being linear in the gain): for gains 0.5, 0.6, …, 1 the
mean MPJPE after the pose fit over the validation tracks of every
``--source`` (default both noise kinds, one gain for both), and ``--write`` stores the best as
``inference.gain``, the Denoiser's default. ``--fit-search`` then also chooses the pose fit's
smoothness at that gain, one group at a time (translation, global rotation, fingers; each over
1, 3, 10, 30, 100 with the others held, starting from the checkpoint's own), by the same mean,
and ``--write`` stores it as ``inference.fit``.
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

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--source", default=None, help="default: tracker (online), noisy,tracker (--window)")
    p.add_argument("--window", action="store_true", help="the window denoiser's gain (inference.gain)")
    p.add_argument("--write", action="store_true", help="store the best gain in the checkpoint's config")
    p.add_argument(
        "--fit-search",
        action="store_true",
        help="--window: also choose the pose-fit smoothness (inference.fit)",
    )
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
    if a.window:
        return _window(a, ds, path, cfg, cfg_path, sids, t_all)
    a.source = a.source or "tracker"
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
    how = (f"the checkpoint's {len(sids)} validation sequences ({a.source} noise), gains 0-1 by 0.1, "
           "online denoiser then streaming IK (bench/online_gain.py)")  # fmt: skip
    _finish(a, cfg, cfg_path, result, "online_gain", how)


def _window(a, ds, path, cfg, cfg_path, sids, t_all) -> None:
    from tqdm import tqdm

    from gshoi.denoiser import DenoiseConfig, Denoiser
    from gshoi.eval.metrics import mpjpe

    sources = (a.source or "noisy,tracker").split(",")
    gains = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    base = Denoiser(path, config=DenoiseConfig(gdp="off"))
    rows = {s: {g: {"network_mm": [], "fit_mm": []} for g in gains} for s in sources}
    inputs = {s: [] for s in sources}
    kept = []  # (source, track, gt, noisy joints, the network's joints at gain 1), for --fit-search
    for sid in tqdm(sids, desc="window gain (val)", unit="seq"):
        gt = np.asarray(ds.load_track(sid, "gt").keypoints, dtype=np.float64)
        g_obj = ds.object_gaussians(ds.object_of(sid))
        for s in sources:
            track = ds.load_track(sid, s)
            inputs[s].append(mpjpe(track.keypoints, gt))
            # The decode is linear in the gain (each window: noisy + gain · Δ, then the window
            # mean), so one network pass serves every gain; only the pose fit is rerun.
            noisy = torch.as_tensor(track.keypoints).float()
            full = base.with_config(gain=1.0).denoise_joints(noisy, g_obj)[0]
            if a.fit_search:
                kept.append((s, track, gt, noisy, full))
            for g in gains:
                joints = noisy + g * (full - noisy)
                rows[s][g]["network_mm"].append(mpjpe(joints.numpy(), gt))
                rows[s][g]["fit_mm"].append(mpjpe(base.fit(joints, track).keypoints, gt))
    table = {s: {str(g): {k: round(float(np.mean(v)), 3) for k, v in r.items()} for g, r in rs.items()}
             for s, rs in rows.items()}  # fmt: skip
    best = min(gains, key=lambda g: np.mean([table[s][str(g)]["fit_mm"] for s in sources]))
    result = {
        "benchmark": "window denoiser gain on the validation tracks (after the pose fit, GDP off)",
        "checkpoint": str(path), "data": a.data, "sources": sources, "sequences": len(sids),
        "input_mm": {s: round(float(np.mean(v)), 3) for s, v in inputs.items()},
        "gains": table, "best_gain": best, "written": bool(a.write),
        "seconds": round(time.perf_counter() - t_all, 1),
    }  # fmt: skip
    how = (f"the checkpoint's {len(sids)} validation sequences ({', '.join(sources)} noise), gains 0.5-1 "
           "by 0.1, mean MPJPE after the pose fit (bench/online_gain.py --window)")  # fmt: skip
    if a.fit_search:
        result["fit_search"] = _fit_search(base, kept, sources, best)
        if a.write:
            cfg.setdefault("inference", {})["fit"] = result["fit_search"]["best"]
            cfg["inference"]["fit_chosen_on"] = (
                f"the checkpoint's {len(sids)} validation sequences ({', '.join(sources)} noise) at gain "
                f"{best}, one group at a time over 1-100 (bench/online_gain.py --window --fit-search)"
            )
        result["seconds"] = round(time.perf_counter() - t_all, 1)
    _finish(a, cfg, cfg_path, result, "gain", how)


def _fit_search(base, kept, sources, gain) -> dict:
    """Coordinate search of the pose-fit smoothness at ``gain``: mean MPJPE (mm) over ``sources``."""
    from tqdm import tqdm

    from gshoi.eval.metrics import mpjpe
    from gshoi.hand.fit import Smoothness

    seen: dict[tuple[float, float, float], dict] = {}

    def score(w: tuple[float, float, float]) -> float:
        if w not in seen:
            per = {s: [] for s in sources}
            for s, track, gt, noisy, full in tqdm(kept, desc=f"fit {w}", unit="track", leave=False):
                joints = noisy + gain * (full - noisy)
                fitted = base.fit(joints, track, smooth=Smoothness(*w, order=2))
                per[s].append(mpjpe(fitted.keypoints, gt))
            means = {s: float(np.mean(v)) for s, v in per.items()}
            seen[w] = {
                **{s: round(v, 3) for s, v in means.items()},
                "mean": round(float(np.mean(list(means.values()))), 3),
            }
        return seen[w]["mean"]

    start = base.inference["fit"]
    w = [float(start["trans"]), float(start["rot"]), float(start["fingers"])]
    for i in range(3):
        best_v = min((1.0, 3.0, 10.0, 30.0, 100.0), key=lambda v: score(tuple(w[:i] + [v] + w[i + 1 :])))
        w[i] = best_v
    best = {"trans": w[0], "rot": w[1], "fingers": w[2]}
    table = {f"{k[0]:g}/{k[1]:g}/{k[2]:g}": v for k, v in sorted(seen.items(), key=lambda kv: kv[1]["mean"])}
    return {"gain": gain, "start": dict(start), "best": best, "tried_trans_rot_fingers": table}


def _finish(a, cfg: dict, cfg_path: Path, result: dict, key: str, how: str) -> None:
    """With ``--write``, store the best gain as ``inference.KEY`` (and how it was chosen); print
    (and with ``--out`` save) the JSON."""
    from gshoi.versions import emit_report

    if a.write:
        cfg.setdefault("inference", {})[key] = result["best_gain"]
        cfg["inference"][f"{key}_chosen_on"] = how
        cfg_path.write_text(json.dumps(cfg, indent=1) + "\n")
    emit_report(result, a.out)


if __name__ == "__main__":
    main()
