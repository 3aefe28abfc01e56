"""The teleop loop's online denoising against One Euro, replayed through the live loop; ONE JSON object.

    python bench/teleop_online.py --data DIR [--source tracker] [--servo sim|none] \
        [--checkpoint [NAME=]DIR|shipped:NAME ...] [--limit N] [--every K] [--tune-every K] [--out FILE.json]

``--checkpoint`` repeats: one online row per checkpoint (default: the loop's own,
``gshoi.online.ONLINE_DEFAULT``).
``--every K`` / ``--tune-every K`` take every K-th sequence of the test / tuning split (id order,
so a large split's subset still spreads over its objects).

1. **Tune One Euro on the train split only.** Each train track (``--source`` noise) goes frame by
   frame through the loop's streaming IK, as in the loop; a grid of One Euro parameters
   (min cutoff × β wrist × β fingers) filters those keypoints, and the lowest mean MPJPE
   against GT wins.
2. **Replay the test split through the live loop.** Each test track plays in real time from a
   :class:`hardware.trackers.replay.ReplayTracker` into a live :class:`TeleopLoop` at 120 Hz,
   driving ``--servo sim`` (the MuJoCo LEAP hand, with the track's object in the scene) or
   ``none``, once per method: IK only, One Euro (teleop defaults), One Euro (tuned), and the
   online denoiser (``--denoise online``: its worker; each frame is sent at once and again
   denoised). An observer keeps the keypoints each accepted frame was retargeted from.

Per method: MPJPE (mm) and jitter (m/s²) of the last keypoints each frame was retargeted from
(for the online mode, its denoised version when that came before the next frame), and the
tick-weighted MPJPE (at every tick, the keypoints in effect against their frame's GT, so the
ticks a frame spends undenoised count); penetration depth of the hand fitted to the per-frame
keypoints (the same pose fit for every method, so PD compares the keypoints) into the object's
mesh; the loop's tracker-to-servo latency p99; and for the online mode its worker's rate and
latency (submit → result) and the added latency (a frame's undenoised servo write → its
denoised one).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import logging
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

MIN_CUTOFF = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
BETA = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0)
OBJECT_POSE = np.array([[1, 0, 0, 0.16], [0, 1, 0, 0.06], [0, 0, 1, -0.0375], [0, 0, 0, 1.0]])


def ik_keypoints(keypoints: np.ndarray, side: str = "right") -> np.ndarray:
    """The loop's streaming IK over tracker keypoints [F, 21, 3], frame by frame: [F, 21, 3]."""
    from gshoi.hand import OpenHand
    from gshoi.hand.stream_ik import StreamingIK
    from hardware.teleop.config import TeleopConfig

    ik = StreamingIK(OpenHand(side=side), iterations=TeleopConfig().ik_iterations)
    out = []
    for f in np.asarray(keypoints, dtype=np.float64):
        r = ik.step(f, np.ones(21))
        out.append(r.keypoints if r.solved else (out[-1] if out else f))
    return np.asarray(out)


def tracker_keypoints(track) -> np.ndarray:
    """What a replayed track's tracker plays: [F, 21, 3] (as :class:`ReplayTracker`)."""
    return np.asarray(track.extras.get("tracker_keypoints", track.keypoints), dtype=np.float64)


def one_euro(kp: np.ndarray, fps: float, mc: float, bw: float, bf: float) -> np.ndarray:
    from hardware.teleop.oneeuro import HandOneEuro

    f = HandOneEuro(mc, bw, bf)
    return np.asarray([f(k, i / fps) for i, k in enumerate(kp)])


def tune(ds, split: str, source: str, every: int = 1) -> dict:
    """Grid-search One Euro on ``split``'s IK keypoints (module docstring, step 1)."""
    from tqdm import tqdm

    from gshoi.eval.metrics import mpjpe

    data = []
    for sid in tqdm(ds.sequences(split, every=every), desc=f"IK {split}", unit="seq"):
        tr = ds.load_track(sid, source)
        gt = np.asarray(ds.load_track(sid, "gt").keypoints)
        data.append((ik_keypoints(tracker_keypoints(tr), tr.side), gt, float(tr.fps)))
    grid = {}
    for mc, bw, bf in tqdm(list(itertools.product(MIN_CUTOFF, BETA, BETA)), desc="One Euro grid"):
        grid[(mc, bw, bf)] = float(np.mean([mpjpe(one_euro(k, fps, mc, bw, bf), g) for k, g, fps in data]))
    best = min(grid, key=grid.get)
    return {
        "split": split,
        "every": every,
        "sequences": len(data),
        "grid": {"min_cutoff": MIN_CUTOFF, "beta_wrist": BETA, "beta_fingers": BETA},
        "best": {"min_cutoff": best[0], "beta_wrist": best[1], "beta_fingers": best[2]},
        "best_mpjpe_mm": round(grid[best], 3),
        "ik_only_mpjpe_mm": round(float(np.mean([mpjpe(k, g) for k, g, _ in data])), 3),
        "teleop_defaults_mpjpe_mm": round(grid[(0.5, 5.0, 1.0)], 3),
    }


@functools.cache
def _scene(mesh_path: str):
    """The compiled LEAP-hand scene with the object (one per object; each servo gets its own
    MjData from it)."""
    from hardware.robots.chain import load_robot_spec
    from hardware.robots.leap_hand import LEAP_YAML
    from sim.leap_hand import build_leap_model

    return build_leap_model(load_robot_spec(LEAP_YAML), mesh_path, OBJECT_POSE)


def make_servo(kind: str, mesh_path: str | None):
    from hardware.servo.config import load_servo_config
    from hardware.servo.null import NullServoHand

    hand = load_servo_config(str(ROOT / "configs" / "leap_hand.yaml"))
    if kind == "none":
        return NullServoHand(hand)
    from hardware.servo.plant import PlantServoHand
    from sim.leap_hand import LeapHandSim

    return PlantServoHand(hand, LeapHandSim(_scene(mesh_path), hand.joint_names))


def replay_live(track, gt, cfg, servo, online_fn=None) -> tuple[np.ndarray, float, dict]:
    """One track through the live loop (module docstring, step 2). Returns the last keypoints sent
    for each frame [F, 21, 3] (NaN where no tick used the frame), the tick-weighted MPJPE (mm: at
    every tick, the keypoints in effect against their frame's GT) and the loop's stats."""
    from hardware.teleop.loop import TeleopLoop
    from hardware.trackers.replay import ReplayTracker

    tracker = ReplayTracker(track)
    out = np.full((len(track), 21, 3), np.nan)
    errs: list[float] = []
    cur: list = []
    loop: TeleopLoop | None = None

    def keep(t, command, keypoints):
        f = loop.accepted_frame
        if keypoints is not None and f is not None:
            i = int(f.data.get("frame_index", f.seq - 1))
            out[i] = keypoints
            cur[:] = [i, np.array(keypoints)]
        if cur:
            errs.append(1e3 * float(np.linalg.norm(cur[1] - gt[cur[0]], axis=-1).mean()))

    loop = TeleopLoop(tracker, servo, cfg, online_fn=online_fn, status=False, observers=[keep])
    with loop:
        end = time.monotonic() + len(track) / float(track.fps) + 5.0
        while not tracker.finished and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.1)  # the last frame's ticks
    return out, float(np.mean(errs)) if errs else float("nan"), loop.stats(brief=True)


def fill(kp: np.ndarray) -> np.ndarray:
    """Frames no tick used (two frames within one tick) take the previous frame's keypoints."""
    kp = kp.copy()
    for i in range(len(kp)):
        if not np.isfinite(kp[i]).all():
            kp[i] = kp[i - 1] if i else kp[np.isfinite(kp).all((1, 2))][0]
    return kp


def penetration(kp: np.ndarray, track, mesh, hand) -> dict[str, float]:
    """PD of the hand fitted to keypoints [F, 21, 3] (the same fit for every method)."""
    from gshoi.eval.metrics import hand_points, penetration_depth
    from gshoi.hand.fit import fit_track
    from gshoi.mesh import signed_distance

    fitted = fit_track(hand.hand, torch.as_tensor(kp).float(), track, None)
    pts = hand_points(fitted, hand)
    sdf = signed_distance(pts.reshape(-1, 3), np.asarray(mesh.vertices), np.asarray(mesh.faces))
    return penetration_depth(sdf.reshape(pts.shape[:2]))


def main() -> None:
    from tqdm import tqdm

    from gshoi.data.dataset import Dataset
    from gshoi.eval.dataset import hand_gaussians_for
    from gshoi.eval.metrics import jitter, mpjpe
    from gshoi.online import ONLINE_DEFAULT, OnlineDenoiser
    from gshoi.versions import emit_report
    from hardware.teleop.config import TeleopConfig
    from hardware.teleop.denoise import make_online_fn

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--source", default="tracker")
    p.add_argument("--tune-split", default="train")
    p.add_argument("--split", default="test")
    p.add_argument("--servo", default="sim", choices=["sim", "none"])
    p.add_argument("--checkpoint", action="append", default=[], help="[NAME=]DIR (repeatable)")
    p.add_argument("--limit", type=int, default=0, help="only the first N test sequences")
    p.add_argument("--every", type=int, default=1, help="every K-th test sequence (id order)")
    p.add_argument("--tune-every", type=int, default=1, help="every K-th tuning sequence (id order)")
    p.add_argument("--out")
    a = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    t_all = time.perf_counter()
    ds = Dataset.open(a.data)
    tuned = tune(ds, a.tune_split, a.source, a.tune_every)
    b = tuned["best"]
    methods = {
        "ik only": TeleopConfig(),
        "one euro (teleop defaults)": TeleopConfig(filter="oneeuro"),
        "one euro (tuned on train)": TeleopConfig(
            filter="oneeuro", oneeuro_min_cutoff=b["min_cutoff"], oneeuro_beta_wrist=b["beta_wrist"],
            oneeuro_beta_fingers=b["beta_fingers"],
        ),
    }  # fmt: skip
    online_of: dict[str, str] = {}  # method → checkpoint
    specs = a.checkpoint or [f"shipped:{ONLINE_DEFAULT}"]
    for spec in specs:
        name, sep, path = spec.partition("=")
        name, path = (name, path) if sep else (spec, spec)
        method = f"online denoiser ({name})" if len(specs) > 1 else "online denoiser"
        methods[method], online_of[method] = TeleopConfig(denoise="online"), path
    sids = ds.sequences(a.split, every=a.every)[: a.limit or None]
    rows: dict[str, dict[str, list]] = {m: {} for m in methods}
    hand = hand_gaussians_for("right")
    live: dict[tuple[str, str], OnlineDenoiser] = {}
    for sid in tqdm(sids, desc=f"loop {a.split}/{a.source}", unit="seq"):
        oid = ds.object_of(sid)
        track = ds.load_track(sid, a.source)
        gt = np.asarray(ds.load_track(sid, "gt").keypoints, dtype=np.float64)
        mesh = ds.object_mesh(oid)
        mesh_path = str(ds.root / "objects" / oid / "mesh.obj") if a.servo == "sim" else None
        for name, cfg in methods.items():
            fn = None
            if cfg.denoise == "online":
                key = (oid, online_of[name])
                if key not in live:
                    live[key] = OnlineDenoiser(ds.object_gaussians(oid), online_of[name])
                live[key].reset()
                fn = make_online_fn(live[key])  # the benchmark's tracks are in the object's frame
            kp, tick_mpjpe, st = replay_live(track, gt, cfg, make_servo(a.servo, mesh_path), fn)
            r = rows[name]
            r.setdefault("mpjpe_ticks_mm", []).append(tick_mpjpe)
            r.setdefault("frames_missed", []).append(int((~np.isfinite(kp).all((1, 2))).sum()))
            kp = fill(kp)
            r.setdefault("mpjpe_mm", []).append(mpjpe(kp, gt))
            r.setdefault("jitter_mps2", []).append(jitter(kp, float(track.fps)))
            for k, v in penetration(kp, track, mesh, hand).items():
                r.setdefault(k, []).append(v)
            r.setdefault("loop_hz", []).append(st["loop_hz"])
            r.setdefault("latency_p99_ms", []).append(st["latency_p99_ms"])
            if "online" in st:
                o = st["online"]
                for k in ("rate_hz", "latency_p99_ms", "compute_p50_ms", "added_latency_p50_ms",
                          "added_latency_p99_ms", "applied", "superseded", "late", "failures"):  # fmt: skip
                    r.setdefault(f"online_{k}", []).append(o[k])
                r.setdefault("online_stage_p99_ms", []).append(st["stages"]["online"]["p99_ms"])
    summary = {}
    for name, r in rows.items():
        s = {}
        for k, v in r.items():
            v = [x for x in v if x is not None]
            if not v:
                continue
            if k in (
                "frames_missed",
                "online_applied",
                "online_superseded",
                "online_late",
                "online_failures",
            ):
                s[k] = int(np.sum(v))
            elif k.endswith("p99_ms") or k == "pd_max_mm":
                s[k] = round(float(np.max(v) if k == "pd_max_mm" else np.percentile(v, 99)), 3)
            else:
                s[k] = round(float(np.mean(v)), 3)
        summary[name] = s
    result = {
        "benchmark": "teleop loop: online denoising against One Euro, live replay of benchmark tracks",
        "data": a.data, "split": a.split, "source": a.source, "servo": a.servo, "sequences": len(sids),
        "every": a.every, "checkpoints": {m: str(c) for m, c in online_of.items()},
        "one_euro_tuning": tuned,
        "methods": summary,
        "notes": "per-track means; *_p99_ms: the 99th percentile over the tracks' own p99s; pd_max_mm: max",
        "load_average": os.getloadavg(),
        "seconds": round(time.perf_counter() - t_all, 1),
    }  # fmt: skip
    emit_report(result, a.out)


if __name__ == "__main__":
    main()
