"""Physical grasp checks: simulation displacement, the six-direction test, penetration.

* **Six-direction test** (after DexGraspNet): gravity along ±x, ±y, ±z of the object frame
  in turn, the hand holding the frame's pose (mocap wrist, position-controlled fingers
  squeezing ``squeeze_rad`` past the pose). Two criteria (``StabilityConfig.criterion``):

  - ``"settle"`` (default): first the grip settles with gravity off for ``settle_s`` (the
    squeeze alone moves an object by millimetres to centimetres); the settle fails every
    direction when it moves the object more than ``max_settle_disp_mm`` or leaves no contact.
    Each direction then starts from the settled state (qpos, qvel, act, ctrl, mocap, warm
    start) and succeeds when, over its ``duration_s``, the object's centre of mass stays
    within ``success_disp_mm`` of its settled position, hand–object contact is never absent
    for longer than ``contact_grace_s``, and the hand still touches it (closer than
    ``contact_dist_mm``) at the end. Every rule but the last is final once broken, so a
    direction can stop there (``early_abort``) without changing any verdict.
  - ``"release"`` (the criterion before benchmark v2): each direction starts from the
    release pose (object at rest at its frame's origin) and succeeds when its displacement
    from there after ``duration_s`` is below ``success_disp_mm`` and the hand still touches.

  ``success_6dir`` is the fraction of the six that succeed. With ``min_rate`` the test
  stops once the remaining directions can no longer reach it (the rest are ``skipped``;
  the rate is then a lower bound that is below ``min_rate``).
* **Simulation displacement** (ObMan): the −z run's displacement after ``duration_s``
  (from the settled pose under ``"settle"``, from the release pose under ``"release"``).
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

CRITERIA = ("settle", "release")


def _steps(scene: Scene, seconds: float) -> int:
    return max(0, round(seconds / scene.model.opt.timestep))


def _set_gravity(scene: Scene, gravity_dir) -> None:
    g = np.asarray(gravity_dir, np.float64)
    norm = float(np.linalg.norm(g))
    scene.model.opt.gravity[:] = 0.0 if norm == 0 else scene.config.stability.gravity * g / norm


def _contact_pairs(scene: Scene) -> np.ndarray | None:
    """[ngeom, ngeom] True where a contact between the two geoms is a hand–object one; None when
    every contact the model can make is (gshoi's scenes: hand and object geoms only, neither
    colliding with its own kind), so that any contact at all means the hand touches the object."""
    m = scene.model
    role = np.zeros(m.ngeom, np.int8)
    role[scene.object_geoms] = 1
    role[scene.hand_geoms] = 2
    pairs = (role[:, None] + role[None, :]) == 3
    ct, ca = m.geom_contype.astype(np.int64), m.geom_conaffinity.astype(np.int64)
    can_touch = ((ct[:, None] & ca[None, :]) | (ct[None, :] & ca[:, None])) != 0
    return None if not (can_touch & ~pairs).any() else pairs


def _touching(pairs: np.ndarray | None, d) -> bool:
    """Whether MuJoCo has at least one hand–object contact in ``d`` (from its last collision pass)."""
    if d.ncon == 0:
        return False
    if pairs is None:
        return True
    g = d.contact.geom
    return bool(pairs[g[:, 0], g[:, 1]].any())


def _finite(d) -> bool:
    return bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())


def _simulate(scene: Scene, d, steps: int, start: np.ndarray, *, abort: bool) -> dict:
    """Step ``d`` up to ``steps`` times from its current state; track the peak centre-of-mass
    displacement from ``start`` [3] (m) and the longest run of steps without hand–object contact.

    With ``abort`` it stops at the first step that makes the settle criterion's failure final:
    non-finite state, peak displacement over ``success_disp_mm``, or contact absent for more
    than ``contact_grace_s``. Returns the final-state fields of :func:`drop_test` plus
    ``peak_disp_mm``, ``steps``, ``aborted`` (the reason, or None) and ``max_gap_s``.
    """
    mujoco = require("mujoco", "sim")
    m, st = scene.model, scene.config.stability
    limit = 1e-3 * st.success_disp_mm
    grace = _steps(scene, st.contact_grace_s)
    body, xipos = scene.object_body, d.xipos
    pairs = _contact_pairs(scene)
    peak, gap, max_gap, reason, done = 0.0, 0, 0, None, 0
    for _ in range(steps):
        mujoco.mj_step(m, d)
        done += 1
        # xipos and the contacts are those of the state this step started from (one step behind).
        disp = math.dist(xipos[body], start)
        if not math.isfinite(disp) or (done % 10 == 0 and not _finite(d)):
            reason = "diverged"
            break
        peak = max(peak, disp)
        gap = 0 if _touching(pairs, d) else gap + 1
        max_gap = max(max_gap, gap)
        if abort and peak > limit:
            reason = "displacement"
            break
        if abort and gap > grace:
            reason = "contact lost"
            break
    out = {
        "steps": done,
        "aborted": reason,
        "max_gap_s": max_gap * m.opt.timestep,
        "contact_held": max_gap <= grace,
    }
    if not _finite(d):
        out.update(aborted="diverged", contact_held=False, finite=False)
        inf = math.inf
        return {"disp_mm": inf, "peak_disp_mm": inf, "contact": False, "min_dist_mm": inf, **out}
    mujoco.mj_forward(m, d)
    disp = float(np.linalg.norm(d.xipos[body] - start))
    dist = min_hand_object_distance(scene, d)
    return {
        "disp_mm": 1e3 * disp,
        "peak_disp_mm": 1e3 * max(peak, disp),
        "contact": bool(dist < 1e-3 * st.contact_dist_mm),
        "min_dist_mm": 1e3 * dist,
        "finite": True,
        **out,
    }


def drop_test(
    scene: Scene, state: FrameState, gravity_dir, *, duration: float | None = None, data=None
) -> dict:
    """Hold the pose, release the object under gravity along ``gravity_dir`` [3] for ``duration`` s.

    The release criterion's run: displacement from the release pose. Returns ``disp_mm``
    (centre-of-mass displacement at the end), ``contact`` (hand still touches the object),
    ``min_dist_mm``, ``finite`` (False when the simulation diverged; then ``disp_mm`` is inf)
    and the fields of the run (``peak_disp_mm``, ``steps``, ``max_gap_s``).
    """
    mujoco = require("mujoco", "sim")
    cfg = scene.config
    d = mujoco.MjData(scene.model) if data is None else data
    T = cfg.stability.duration_s if duration is None else duration
    _set_gravity(scene, gravity_dir)
    apply_frame(scene, d, state)
    start = d.xipos[scene.object_body].copy()
    return _simulate(scene, d, max(1, _steps(scene, T)), start, abort=False)


def settle(scene: Scene, state: FrameState, data, *, seconds: float | None = None) -> dict:
    """Let the grip settle with gravity off: reset ``data`` to the frame, step ``seconds``
    (default ``settle_s``), leave the settled state in ``data``.

    Returns ``settle_disp_mm`` (the object's centre-of-mass displacement from the release
    pose), ``contact``, ``min_dist_mm``, ``finite``, ``steps`` and ``ok`` (finite, moved at
    most ``max_settle_disp_mm`` and still touching: the directions can be tested).
    """
    st = scene.config.stability
    T = st.settle_s if seconds is None else seconds
    _set_gravity(scene, (0.0, 0.0, 0.0))
    apply_frame(scene, data, state)
    start = data.xipos[scene.object_body].copy()
    r = _simulate(scene, data, _steps(scene, T), start, abort=False)
    ok = r["finite"] and r["disp_mm"] <= st.max_settle_disp_mm and r["contact"]
    return {
        "settle_disp_mm": r["disp_mm"],
        "contact": r["contact"],
        "min_dist_mm": r["min_dist_mm"],
        "finite": r["finite"],
        "steps": r["steps"],
        "ok": bool(ok),
    }


def _skipped(reason: str) -> dict:
    return {
        "disp_mm": math.nan,
        "peak_disp_mm": math.nan,
        "contact": False,
        "min_dist_mm": math.nan,
        "finite": True,
        "steps": 0,
        "aborted": None,
        "max_gap_s": 0.0,
        "contact_held": False,
        "skipped": reason,
        "success": False,
    }


def _criterion(scene: Scene, criterion: str | None) -> str:
    c = scene.config.stability.criterion if criterion is None else criterion
    if c not in CRITERIA:
        raise GshoiError(
            f"stability criterion must be one of {CRITERIA}, got {c!r} "
            "(set stability.criterion in the sim config)"
        )
    return c


def six_direction_test(
    scene: Scene,
    state: FrameState,
    *,
    duration: float | None = None,
    criterion: str | None = None,
    min_rate: float | None = None,
    early_abort: bool = True,
) -> dict:
    """The six gravity directions: per-direction results and ``success_6dir`` (fraction in [0, 1]).

    Args:
        duration: seconds per direction (default ``duration_s``).
        criterion: ``"settle"`` or ``"release"`` (default ``StabilityConfig.criterion``).
        min_rate: stop once the directions left cannot lift the rate to this (the rest are
            reported ``skipped``); None runs all six.
        early_abort: under ``"settle"``, stop a direction at its first final failure and skip
            every direction when the settle fails; verdicts are the same either way (False:
            full-length runs, for reporting displacements).
    Returns:
        ``directions`` (name → run fields + ``success``), ``success_6dir``, ``criterion``,
        ``settle`` (the :func:`settle` result, None under ``"release"``), ``stopped_early``
        and ``steps`` (simulated steps in all, the settle included).
    """
    mujoco = require("mujoco", "sim")
    crit = _criterion(scene, criterion)
    st = scene.config.stability
    T = st.duration_s if duration is None else duration
    limit = st.success_disp_mm
    d = mujoco.MjData(scene.model)
    settled = None
    total = 0
    if crit == "settle":
        settled = settle(scene, state, d)
        total += settled["steps"]
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        snapshot = np.empty(mujoco.mj_stateSize(scene.model, spec))
        mujoco.mj_getState(scene.model, d, snapshot, spec)
    runs: dict[str, dict] = {}
    wins, stopped = 0, False
    for i, (name, direction) in enumerate(SIX_DIRECTIONS):
        if stopped:
            runs[name] = _skipped("min_rate out of reach")
            continue
        if crit == "release":
            r = drop_test(scene, state, direction, duration=duration, data=d)
            r["success"] = bool(r["finite"] and r["disp_mm"] < limit and r["contact"])
        elif early_abort and not settled["ok"]:
            r = _skipped("settle failed")
        else:
            mujoco.mj_setState(scene.model, d, snapshot, spec)
            _set_gravity(scene, direction)
            mujoco.mj_forward(scene.model, d)
            start = d.xipos[scene.object_body].copy()
            r = _simulate(scene, d, max(1, _steps(scene, T)), start, abort=early_abort)
            r["success"] = bool(
                settled["ok"]
                and r["finite"]
                and r["peak_disp_mm"] < limit
                and r["contact_held"]
                and r["contact"]
            )
        total += r["steps"]
        wins += r["success"]
        runs[name] = r
        left = len(SIX_DIRECTIONS) - i - 1
        if min_rate is not None and (wins + left) / len(SIX_DIRECTIONS) < min_rate - 1e-9:
            stopped = left > 0
    rate = sum(r["success"] for r in runs.values()) / len(runs)
    return {
        "directions": runs,
        "success_6dir": rate,
        "criterion": crit,
        "settle": settled,
        "stopped_early": stopped,
        "steps": total,
    }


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
    """Every metric of one frame (the keys of :data:`sim.constants.METRIC_KEYS` plus details).

    Directions run their full ``duration_s`` (no early abort), so ``sim_disp_mm`` and every
    direction's displacement are complete; ``settle_disp_mm`` is None under ``"release"``.
    """
    six = six_direction_test(scene, state, duration=duration, early_abort=False)
    pen = initial_penetration(scene, state)
    settled = six["settle"]
    return {
        "sim_disp_mm": six["directions"]["-z"]["disp_mm"],
        "success_6dir": six["success_6dir"],
        **pen,
        "settle_disp_mm": None if settled is None else settled["settle_disp_mm"],
        "settle_ok": None if settled is None else settled["ok"],
        "criterion": six["criterion"],
        "finite": all(r["finite"] for r in six["directions"].values())
        and (settled is None or settled["finite"]),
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
    keys = list(METRIC_KEYS)
    if frames and all(f.get("settle_disp_mm") is not None for f in frames):
        keys.append("settle_disp_mm")
    for key in keys:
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
    if "settle_disp_mm" in keys:
        counts["settle_failed"] = sum(not f["settle_ok"] for f in frames)
    if limit is not None:
        counts["held_under_gravity"] = sum(f["sim_disp_mm"] < limit for f in frames)
    return {"aggregate": agg, "counts": counts}
