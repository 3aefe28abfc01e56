"""Physical grasp checks: simulation displacement, the six-direction test, penetration.

* **Simulation displacement** (ObMan): the hand holds the frame's pose (mocap wrist,
  position-controlled fingers), the object starts at rest at its frame's origin and is
  released under gravity (−z of the object frame); after ``duration_s`` the displacement
  of its centre of mass, in mm.
* **Six-direction test** (DexGraspNet): the same with gravity along ±x, ±y, ±z of the
  object frame; a direction succeeds when the displacement is below ``success_disp_mm``
  and the hand still touches the object (distance below ``contact_dist_mm``) at the end.
  ``success_6dir`` is the fraction of the six that succeed. The −z run is the
  simulation displacement.
* **Penetration** at the initial pose (:mod:`sim.penetration`).

:func:`evaluate_frames` is the library entry point (the benchmark's batch form calls it);
it runs frames in parallel worker processes and returns per-frame dictionaries.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed

import numpy as np

from gshoi.errors import GshoiError, require
from sim.constants import METRIC_KEYS, SIX_DIRECTIONS
from sim.penetration import contact_penetration, intersection_volume, min_hand_object_distance
from sim.scene import FrameState, Scene, apply_frame

log = logging.getLogger(__name__)


def drop_test(
    scene: Scene, state: FrameState, gravity_dir, *, duration: float | None = None, data=None
) -> dict:
    """Hold the pose, release the object under gravity along ``gravity_dir`` [3] for ``duration`` s.

    Returns ``disp_mm`` (centre-of-mass displacement), ``contact`` (hand still touches the
    object), ``min_dist_mm`` and ``finite`` (False when the simulation diverged; then
    ``disp_mm`` is inf).
    """
    mujoco = require("mujoco", "sim")
    cfg = scene.config
    m = scene.model
    d = mujoco.MjData(m) if data is None else data
    T = cfg.stability.duration_s if duration is None else duration
    g = np.asarray(gravity_dir, np.float64)
    m.opt.gravity[:] = cfg.stability.gravity * g / np.linalg.norm(g)
    apply_frame(scene, d, state)
    start = d.xipos[scene.object_body].copy()
    steps = max(1, round(T / m.opt.timestep))
    for _ in range(steps):
        mujoco.mj_step(m, d)
    finite = bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())
    if not finite:
        return {"disp_mm": math.inf, "contact": False, "min_dist_mm": math.inf, "finite": False}
    mujoco.mj_forward(m, d)
    disp = float(np.linalg.norm(d.xipos[scene.object_body] - start))
    dist = min_hand_object_distance(scene, d)
    return {
        "disp_mm": 1e3 * disp,
        "contact": bool(dist < 1e-3 * cfg.stability.contact_dist_mm),
        "min_dist_mm": 1e3 * dist,
        "finite": True,
    }


def six_direction_test(scene: Scene, state: FrameState, *, duration: float | None = None) -> dict:
    """The six gravity directions: per-direction results and ``success_6dir`` (fraction in [0, 1])."""
    mujoco = require("mujoco", "sim")
    d = mujoco.MjData(scene.model)
    limit = scene.config.stability.success_disp_mm
    runs = {}
    for name, direction in SIX_DIRECTIONS:
        r = drop_test(scene, state, direction, duration=duration, data=d)
        r["success"] = bool(r["finite"] and r["disp_mm"] < limit and r["contact"])
        runs[name] = r
    rate = sum(r["success"] for r in runs.values()) / len(runs)
    return {"directions": runs, "success_6dir": rate}


def initial_penetration(scene: Scene, state: FrameState) -> dict:
    """Contact penetration (mm) and intersection volume (cm³) at the frame's pose, before any step."""
    mujoco = require("mujoco", "sim")
    d = mujoco.MjData(scene.model)
    apply_frame(scene, d, state)
    pmax, pmean, n = contact_penetration(scene, d)
    pitch = 1e-3 * scene.config.penetration.voxel_pitch_mm
    iv = intersection_volume(state.skin, scene.hand_faces, scene.object_vertices, scene.object_faces, pitch)
    return {"pen_max_mm": pmax, "pen_mean_mm": pmean, "pen_contacts": n, "iv_cm3": iv * 1e6}


def evaluate_frame(scene: Scene, state: FrameState, *, duration: float | None = None) -> dict:
    """Every metric of one frame (the keys of :data:`sim.constants.METRIC_KEYS` plus details)."""
    six = six_direction_test(scene, state, duration=duration)
    pen = initial_penetration(scene, state)
    return {
        "sim_disp_mm": six["directions"]["-z"]["disp_mm"],
        "success_6dir": six["success_6dir"],
        **pen,
        "finite": all(r["finite"] for r in six["directions"].values()),
        "directions": six["directions"],
    }


# -- parallel evaluation -----------------------------------------------------------------

_WORKER_SCENE: Scene | None = None


def _init_worker(scene: Scene) -> None:
    global _WORKER_SCENE
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _WORKER_SCENE = scene


def _run_one(args: tuple[int, FrameState, float | None]) -> tuple[int, dict]:
    index, state, duration = args
    assert _WORKER_SCENE is not None
    return index, evaluate_frame(_WORKER_SCENE, state, duration=duration)


def evaluate_frames(
    scene: Scene,
    states: Sequence[FrameState],
    *,
    indices: Sequence[int] | None = None,
    workers: int = 1,
    duration: float | None = None,
    progress: bool = True,
) -> list[dict]:
    """Evaluate frames (optionally in ``workers`` processes); results in input order, each with ``frame``.

    Results do not depend on ``workers``: every frame is simulated from a fresh state.
    """
    from tqdm import tqdm

    if workers < 1:
        raise GshoiError(f"--workers must be at least 1, got {workers}")
    indices = list(range(len(states))) if indices is None else list(indices)
    jobs = [(i, s, duration) for i, s in zip(indices, states, strict=True)]
    results: dict[int, dict] = {}
    bar = tqdm(total=len(jobs), desc="sim eval", unit="frame", disable=not progress or len(jobs) < 2)
    if workers == 1 or len(jobs) < 2:
        _init_worker(scene)
        for job in jobs:
            i, r = _run_one(job)
            results[i] = r
            bar.update()
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # the parent may hold torch/OpenMP threads: never fork it
        with ProcessPoolExecutor(
            max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=_init_worker, initargs=(scene,)
        ) as pool:
            for fut in as_completed([pool.submit(_run_one, job) for job in jobs]):
                i, r = fut.result()
                results[i] = r
                bar.update()
    bar.close()
    return [{"frame": i, **results[i]} for i in indices]


def aggregate(frames: Sequence[dict], scene: Scene | None = None) -> dict:
    """Mean, std and max of each metric over frames, plus counts."""
    agg: dict = {}
    for key in METRIC_KEYS:
        vals = np.array([f[key] for f in frames], dtype=np.float64)
        finite = vals[np.isfinite(vals)]
        agg[key] = {
            "mean": float(finite.mean()) if len(finite) else math.nan,
            "std": float(finite.std()) if len(finite) else math.nan,
            "max": float(finite.max()) if len(finite) else math.nan,
        }
    limit = None if scene is None else scene.config.stability.success_disp_mm
    counts = {
        "frames": len(frames),
        "all_six_succeed": sum(f["success_6dir"] == 1.0 for f in frames),
        "diverged": sum(not f["finite"] for f in frames),
    }
    if limit is not None:
        counts["held_under_gravity"] = sum(f["sim_disp_mm"] < limit for f in frames)
    return {"aggregate": agg, "counts": counts}
