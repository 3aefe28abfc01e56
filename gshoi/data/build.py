"""The benchmark dataset builder behind ``gshoi dataset make`` (docs/dataset.md).

Two phases, so that the noise is drawn only once every ground-truth track exists:

1. **objects and GT** (parallel over objects): for each object write ``mesh.obj``, fit its
   Gaussians (:func:`gshoi.gaussians.object_fit.fit_object_gaussians`, settings from the
   preset), synthesise its grasps (preset ``synth``: ``sim``, the injected ``synthesizer``
   that closes the hand in MuJoCo, or ``v1``, :func:`gshoi.data.grasps.synthesize_grasps`
   optionally filtered by an injected ``accept``), write ``gt.npz`` per sequence and last a ``done``
   marker holding the object's manifest entries. A rerun skips objects with a ``done``
   marker; the manifest is rewritten after every object, so a killed build loses at most
   the objects in flight. Every file is written atomically (:func:`gshoi.io.atomic_path`),
   the ``done`` marker last, so an object without one is rebuilt from scratch, to the same
   bytes (all its seeds derive from the dataset seed and its id).
2. **noise**: the 24-component :class:`~gshoi.data.noise.PosePCA` of the *train* split's GT
   finger poses (``pca.npz``), the paper protocol's pose std calibrated to the target input
   MPJPE (:func:`~gshoi.data.noise.calibrate_pose_std`), then ``noisy.npz`` (and
   ``tracker.npz``) per sequence, each seeded from the dataset seed and the sequence id.

A ``deadline`` (``--max-seconds``, or SIGTERM in the CLI) stops the build at the next object
boundary: objects in flight finish, no new one starts, the manifest says ``"status":
"stopped"`` and :class:`~gshoi.errors.Stopped` is raised; the same command resumes.

Presets live in :mod:`gshoi.data.presets` (:data:`PRESETS`), mirrored in ``configs/benchmark.yaml``
(a test keeps them equal); ``preset`` may also be a YAML file or a dict (``base:`` names
the preset it overrides).
"""

from __future__ import annotations

import json
import logging
import shlex
import sys
import time
import zlib
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.data.dataset import FORMAT, DatasetWriter, check_name
from gshoi.data.presets import PRESETS, SIM_GRASP_KINDS, SYNTHS, load_preset
from gshoi.deadline import Deadline
from gshoi.errors import GshoiError, Stopped
from gshoi.io import atomic_write, is_temp, json_default, remove_stale_temps

log = logging.getLogger(__name__)

__all__ = [
    "PRESETS",
    "SIM_GRASP_KINDS",
    "assign_splits",
    "build_dataset",
    "derive_seed",
    "load_preset",
    "object_kinds",
    "object_moved_mm",
]

BUILDER_VERSION = 2
_DONE = "done"
#: Phase 1's fitter and the ``synth: v1`` grasp synthesiser: "module:function" (imported in each
#: worker) or a callable. The ``synth: sim`` one is injected (``synthesizer=``): the core never
#: imports ``sim``.
FIT_FN = "gshoi.gaussians.object_fit:fit_object_gaussians"
GRASP_FN = "gshoi.data.grasps:synthesize_grasps"
SPLIT_RULE = (
    "by object: every object of a held-out family goes to test; a family with at least 3 instances "
    "gives its last test_instances_per_family instances to test and the val_instances_per_family before "
    "them to val, keeping at least one in train; user meshes (family 'user', unless held out) give "
    "round(n * user_test_fraction) of their last ids (at least one when n >= 2) to test; the rest is train"
)


# -- seeds and splits -------------------------------------------------------------------------
def derive_seed(seed: int, *tags: str | int) -> int:
    """A 63-bit seed from the dataset seed and tags (object/sequence id, purpose): stable across runs."""
    words = [int(seed) & 0xFFFFFFFF] + [zlib.crc32(str(t).encode()) for t in tags]
    return int(np.random.SeedSequence(words).generate_state(2, np.uint64)[0] >> np.uint64(1))


def assign_splits(
    objects: list[tuple[str, str]],
    *,
    held_out_families=(),
    test_instances_per_family: int = 0,
    val_instances_per_family: int = 0,
    user_test_fraction: float = 0.25,
) -> dict[str, str]:
    """Split objects (``(oid, family)``) into train/val/test, {oid: split}; the rule is :data:`SPLIT_RULE`."""
    by_family: dict[str, list[str]] = {}
    for oid, fam in objects:
        by_family.setdefault(fam, []).append(oid)
    split: dict[str, str] = {}
    held = set(held_out_families)
    for fam, ids in by_family.items():
        ids = sorted(ids)
        n_test = n_val = 0
        if fam in held:
            n_test = len(ids)
        elif fam == "user":
            n_test = max(1, round(len(ids) * user_test_fraction)) if len(ids) >= 2 else 0
        elif len(ids) >= 3:
            n_test = min(test_instances_per_family, len(ids) - 1)
            n_val = min(val_instances_per_family, len(ids) - 1 - n_test)
        n_train = len(ids) - n_test - n_val
        for i, oid in enumerate(ids):
            split[oid] = "train" if i < n_train else "val" if i < n_train + n_val else "test"
    return split


# -- phase 1: one object ----------------------------------------------------------------------
def _worker_init(log_level: int) -> None:
    """One torch thread per worker; the parent's log level (warnings reach stderr). Workers ignore
    SIGTERM: a SIGTERM to the process group stops the parent cleanly (it lets the objects in flight
    finish) instead of breaking the pool; they exit when the parent does."""
    import signal

    import torch

    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    torch.set_num_threads(1)
    logging.basicConfig(level=log_level, format="%(levelname)s %(name)s [worker]: %(message)s")


def _resolve(spec: str | Callable) -> Callable:
    """A callable, or ``"module:function"`` imported here (so worker processes import it themselves)."""
    if callable(spec):
        return spec
    import importlib

    mod, name = spec.split(":")
    return getattr(importlib.import_module(mod), name)


def _build_object(job: dict[str, Any]) -> dict[str, Any]:
    """Write one object (mesh, Gaussians, meta), its GT sequences and its ``done`` marker."""
    from gshoi.data.families import make_object, object_meta
    from gshoi.hand import OpenHand

    t0 = time.perf_counter()
    oid, root = job["oid"], Path(job["root"])
    mesh = job["mesh"] if job.get("mesh") is not None else make_object(job["family"], job["object_seed"])
    hand = OpenHand(side="right")
    fit = _resolve(job["fit_fn"])
    gaussians, fit_stats = fit(mesh, **job["fit"], seed=job["fit_seed"], progress=False, threads=1)
    t_fit = time.perf_counter() - t0
    synth = _resolve(job["grasp_fn"])
    kw: dict[str, Any] = {"seed": job["grasp_seed"], "kinds": job["kinds"], "object_id": oid}
    if job.get("max_attempts") is not None:
        kw["max_attempts"] = job["max_attempts"]
    if job["synth"] == "v1":  # sim takes its frames and fps from its phases
        accept = job["accept_factory"](mesh, hand) if job.get("accept_factory") is not None else None
        kw.update(frames=job["frames"], fps=job["fps"], accept=accept)
    grasps = synth(hand, mesh, job["n_sequences"], **kw)
    t_grasp = time.perf_counter() - t0 - t_fit
    writer = DatasetWriter(root)  # for the file layout only: the parent process owns the manifest
    writer.objects, writer.sequences = {}, {}
    meta = {
        **object_meta(mesh), "object_seed": job.get("object_seed"), "fit": fit_stats, "synth": job["synth"],
        "grasp_seed": job["grasp_seed"], "grasp_kinds": job["kinds"], "grasps_requested": job["n_sequences"],
        "grasps_made": len(grasps),
    }  # fmt: skip
    if grasps and "outcomes" in grasps[0].stats:  # the synthesiser's count over all the object's attempts
        meta["grasp_outcomes"] = dict(grasps[0].stats["outcomes"])
    writer.add_object(oid, mesh, gaussians, split=job["split"], meta=meta)
    writer.objects[oid].update(seed=job.get("object_seed"), n_sequences=len(grasps))
    if len(grasps) < job["n_sequences"]:
        log.warning("%s: %d of %d grasps were made", oid, len(grasps), job["n_sequences"])
    for k, g in enumerate(grasps):
        track = g.track if g.track.object_id == oid else replace(g.track, object_id=oid)
        stats = json.loads(json.dumps(g.stats, default=json_default))
        writer.add_sequence(
            f"{oid}_g{k:02d}", oid, track, kind=g.kind, synth=job["synth"], fps=track.fps,
            phases=_phase_counts(track), object_moved_mm=object_moved_mm(track), stats=stats,
        )  # fmt: skip
    timing = {"fit_s": t_fit, "grasps_s": t_grasp, "total_s": time.perf_counter() - t0}
    done = {"oid": oid, "object": writer.objects[oid], "sequences": writer.sequences, "timing": timing}
    atomic_write(root / "objects" / oid / _DONE, json.dumps(done, indent=1, default=json_default))
    return done


def _phase_counts(track) -> dict[str, int] | None:
    """Frames per phase of a track (``PHASES`` names, ``unknown`` for -1), None when unlabelled."""
    from gshoi.data.track import PHASES

    if track.phase is None:
        return None
    ids, n = np.unique(np.asarray(track.phase, np.int64), return_counts=True)
    return {(PHASES[i] if i >= 0 else "unknown"): int(c) for i, c in zip(ids, n, strict=True)}


def object_moved_mm(track) -> float:
    """How far the object travels (mm): the largest distance of ``object_trans`` from frame 0's."""
    t = np.asarray(track.object_trans, np.float64)
    return float(np.linalg.norm(t - t[:1], axis=-1).max() * 1e3)


def _finished(root: Path, oid: str) -> dict | None:
    """The ``done`` record of a finished object whose GT files all exist, else None."""
    path = root / "objects" / oid / _DONE
    if not path.is_file():
        return None
    try:
        done = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    files = [root / "objects" / oid / f for f in ("mesh.obj", "gaussians.ply", "meta.json")]
    files += [root / "sequences" / sid / "gt.npz" for sid in done.get("sequences", {})]
    return done if all(f.is_file() for f in files) else None


# -- planning ---------------------------------------------------------------------------------
def _plan_objects(cfg: dict, seed: int, meshes, mesh_options: dict) -> list[dict]:
    """Object jobs (without the build settings): procedural families × instances, then user meshes."""
    from gshoi.data.families import FAMILIES, object_id
    from gshoi.data.user_mesh import iter_user_meshes

    fams = cfg["families"]
    fams = list(FAMILIES) if fams == "all" else list(fams or [])
    bad = [f for f in fams if f not in FAMILIES]
    if bad:
        raise GshoiError(f"unknown object families {bad}; choose from {sorted(FAMILIES)}")
    n_inst = int(cfg["instances_per_family"])
    if fams and not 1 <= n_inst <= 1000:
        raise GshoiError(f"objects per family must be in 1…1000, got {n_inst}")
    jobs = [
        {"oid": object_id(f, seed * 1000 + i), "family": f, "object_seed": seed * 1000 + i, "mesh": None}
        for f in fams
        for i in range(n_inst)
    ]
    if meshes is not None:
        for mesh in iter_user_meshes(meshes, **mesh_options):
            oid = check_name(mesh.metadata["id"], "user mesh id")
            jobs.append({"oid": oid, "family": "user", "object_seed": None, "mesh": mesh,
                         "source": mesh.metadata.get("source")})  # fmt: skip
    if not jobs:
        raise GshoiError("nothing to build: no families selected and no --meshes directory given")
    return jobs


def _check_out(root: Path) -> None:
    if root.exists() and not root.is_dir():
        raise GshoiError(f"--out {root} exists and is not a directory")
    if root.is_dir() and any(not is_temp(p) for p in root.iterdir()):  # a killed first write leaves a temp
        path = root / "manifest.json"
        try:
            ok = json.loads(path.read_text()).get("format") == FORMAT
        except (OSError, ValueError, AttributeError):
            ok = False
        if not ok:
            raise GshoiError(
                f"--out {root} is a non-empty directory that is not a gshoi dataset (no valid "
                "manifest.json); choose a new or empty directory"
            )


def _versions() -> dict[str, str]:
    from gshoi.versions import installed_versions

    return {**installed_versions(), "builder": str(BUILDER_VERSION)}


# -- the builder ------------------------------------------------------------------------------
def build_dataset(
    out: str | Path,
    preset: str | Path | dict = "small",
    *,
    meshes: str | Path | None = None,
    families: list[str] | None = None,
    objects: int | None = None,
    sequences_per_object: int | None = None,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
    accept_factory: Callable | None = None,
    synth: str | None = None,
    synthesizer: str | Callable | None = None,
    resume: bool = True,
    mesh_options: dict | None = None,
    command: str | None = None,
    deadline: Deadline | float | None = None,
) -> dict[str, Any]:
    """Build (or resume) a benchmark dataset in ``out``; returns the final manifest.

    ``families`` / ``objects`` (instances per procedural family) / ``sequences_per_object``
    override the preset. With ``meshes`` (a directory of user meshes, loaded with
    ``mesh_options`` for :func:`~gshoi.data.user_mesh.load_user_mesh`) and no ``families``,
    only the user meshes are built. ``synth`` (``"sim"`` or ``"v1"``) overrides the preset's
    grasp synthesiser. ``synth: sim`` needs ``synthesizer``, the function that closes the hand
    in MuJoCo (``"module:function"``, imported in each worker, or a picklable callable with
    :func:`sim.synth.synthesize.synthesize_sim_grasps`'s signature; ``gshoi dataset make``
    passes it). ``synth: v1`` uses :data:`GRASP_FN` with ``accept_factory(mesh, hand) ->
    accept``, the per-object grasp filter (picklable when ``workers > 1``). ``resume=False``
    rebuilds objects that are already finished. ``deadline`` (a :class:`~gshoi.deadline.Deadline`
    or seconds) stops the build cleanly at the next object boundary: :class:`~gshoi.errors.Stopped`
    is raised (its ``result`` is the manifest so far) and the same call resumes.
    """
    t_start = time.perf_counter()
    deadline = Deadline.of(deadline)
    root = Path(out)
    cfg = load_preset(preset)
    if families is not None:
        cfg["families"] = list(families)
    elif meshes is not None:
        cfg["families"] = []
    if objects is not None:
        cfg["instances_per_family"] = int(objects)
    if sequences_per_object is not None:
        cfg["sequences_per_object"] = int(sequences_per_object)
    if synth is not None:
        if synth not in SYNTHS:
            raise GshoiError(f"--synth must be one of {', '.join(SYNTHS)}, got {synth!r}")
        cfg["synth"] = synth
    grasp_fn: str | Callable = GRASP_FN
    if cfg["synth"] == "sim":
        if synthesizer is None:
            raise GshoiError(
                "synth: sim needs the MuJoCo grasp synthesiser injected (gshoi dataset make does it; "
                "from Python pass synthesizer='sim.synth.synthesize:synthesize_sim_grasps'), "
                "or use synth: v1"
            )
        grasp_fn = synthesizer
    _check_kinds(cfg)
    if cfg["sequences_per_object"] < 1:
        raise GshoiError(f"sequences per object must be ≥ 1, got {cfg['sequences_per_object']}")
    if workers < 1:
        raise GshoiError(f"--workers must be ≥ 1, got {workers}")
    _check_out(root)
    jobs = _plan_objects(cfg, int(seed), meshes, dict(mesh_options or {}))
    from gshoi.data.families import FAMILIES

    sp = cfg["splits"]
    bad = [f for f in sp["held_out_families"] if f not in FAMILIES and f != "user"]
    if bad:
        raise GshoiError(f"preset: unknown held-out families {bad}; choose from {sorted(FAMILIES)}")
    present = {j["family"] for j in jobs}
    held = [f for f in sp["held_out_families"] if f in present]
    if len(held) < 2 and len(present) > 2:
        log.warning("only %d held-out families (%s) among the selected ones: test objects share "
                    "families with training", len(held), held)  # fmt: skip
    splits = assign_splits(
        [(j["oid"], j["family"]) for j in jobs], held_out_families=sp["held_out_families"],
        test_instances_per_family=sp["test_instances_per_family"],
        val_instances_per_family=sp["val_instances_per_family"], user_test_fraction=sp["user_test_fraction"],
    )  # fmt: skip
    build_key = {
        "preset": cfg, "seed": int(seed), "objects": [j["oid"] for j in jobs],
        "builder_version": BUILDER_VERSION,
    }  # fmt: skip
    stale = remove_stale_temps(root)  # temporary files of a killed build
    if stale:
        log.info("removed %d temporary file(s) left by an interrupted build in %s", stale, root)
    writer = DatasetWriter(root)
    old_key = writer.info.get("build_key")
    if resume and old_key is not None and old_key != json.loads(json.dumps(build_key)):
        diff = sorted(k for k in build_key if json.loads(json.dumps(build_key[k])) != old_key.get(k))
        raise GshoiError(
            f"{root} was built with other settings (differing: {diff}); resuming would mix them. "
            "Use a new --out, or --no-resume to rebuild everything there"
        )
    # Manifest entries come only from finished objects of this plan (their done markers).
    writer.objects, writer.sequences = {}, {}
    writer.info.pop("noise", None)
    writer.info.update(
        preset=cfg["name"], preset_config=cfg, seed=int(seed), build_key=build_key, status="building",
        command=command if command is not None else shlex.join(sys.argv),
        hand_model={"name": "openhand", "side": "right", "shape": "zeros (OpenHand default adult)"},
        held_out_families=held,
        seeds={
            "dataset": int(seed),
            "object_seed": "procedural object seed = 1000 * dataset seed + instance index",
            "fit_seed": "derive_seed(seed, oid, 'fit')", "grasp_seed": "derive_seed(seed, oid, 'grasps')",
            "noise_seed": "derive_seed(seed, sid, 'paper' | 'tracker')",
        },
        split_rule=SPLIT_RULE,
        versions=_versions(), sim_filter=_factory_name(accept_factory) if cfg["synth"] == "v1" else None,
        synth={"name": cfg["synth"], "function": _spec_name(grasp_fn),
               "kinds_rule": _KINDS_RULE[cfg["synth"]]},
    )  # fmt: skip
    timing: dict[str, Any] = {"per_object_s": {}}
    todo = []
    for index, j in enumerate(jobs):
        done = _finished(root, j["oid"]) if resume else None
        if done is not None and done["object"].get("split") == splits[j["oid"]]:
            _merge_done(writer, done, timing)
            continue
        (root / "objects" / j["oid"] / _DONE).unlink(missing_ok=True)
        todo.append({
            **j, "root": str(root), "split": splits[j["oid"]], "fit": dict(cfg["fit"]),
            "fit_seed": derive_seed(seed, j["oid"], "fit") % 2**31,
            "grasp_seed": derive_seed(seed, j["oid"], "grasps"), "n_sequences": cfg["sequences_per_object"],
            "kinds": object_kinds(cfg, index), "frames": int(cfg["frames"]), "fps": float(cfg["fps"]),
            "synth": cfg["synth"], "max_attempts": cfg["max_attempts"], "fit_fn": FIT_FN,
            "grasp_fn": grasp_fn,
            "accept_factory": accept_factory if cfg["synth"] == "v1" else None,
        })  # fmt: skip
    skipped = len(jobs) - len(todo)
    if skipped:
        log.info("resuming %s: %d of %d objects already built", root, skipped, len(jobs))
    writer.write_manifest()
    t1 = time.perf_counter()
    failures, built, stopped = _run_phase1(todo, writer, timing, workers, progress, deadline)
    timing.update(phase1_s=time.perf_counter() - t1, objects_built=built, objects_skipped=skipped,
                  workers=workers)  # fmt: skip
    if stopped:
        if failures:
            writer.info["failed"] = failures
        _stop(writer, timing, deadline, f"{skipped + built} of {len(jobs)} objects are built")
    if failures:
        writer.info.update(status="incomplete", failed=failures, timings=timing)
        writer.write_manifest()
        raise GshoiError(
            f"{len(failures)} object(s) failed ({', '.join(sorted(failures))}); see the log and "
            f"manifest 'failed'. Rerun the same command to retry them (finished objects are kept)"
        )
    writer.info.pop("failed", None)
    if deadline.expired():
        _stop(writer, timing, deadline, f"{skipped + built} of {len(jobs)} objects are built")
    t2 = time.perf_counter()
    writer.info["noise"] = _add_noise(writer, cfg["noise"], int(seed), progress=progress)
    timing.update(phase2_s=time.perf_counter() - t2, total_s=time.perf_counter() - t_start)
    writer.info.update(status="complete", timings=timing)
    for split in ("train", "test"):
        if not any(e["split"] == split for e in writer.sequences.values()):
            log.warning("the %s split has no sequences (grasps rejected?): see objects/*/meta.json", split)
    writer.write_manifest()
    return json.loads((root / "manifest.json").read_text())


def _stop(writer: DatasetWriter, timing: dict, deadline: Deadline, done: str) -> None:
    """Record a clean stop in the manifest and raise :class:`Stopped`."""
    writer.info.update(status="stopped", timings=timing)
    writer.write_manifest()
    raise Stopped(
        f"dataset build stopped ({deadline.reason}) after {deadline.elapsed():.0f} s: {done} and saved in "
        f"{writer.root}; rerun the same command to resume",
        result=json.loads((writer.root / "manifest.json").read_text()),
    )


_KINDS_RULE = {
    "sim": "grasp_kinds (null: SIM_GRASP_KINDS) rotated so that object k of the plan starts at kind k mod n; "
    "attempt a of an object uses its kinds[a mod n]",
    "v1": "grasp_kinds as given (null: gshoi.data.grasps.DEFAULT_SCHEDULE), attempt a uses kinds[a mod n]",
}


def object_kinds(cfg: dict, index: int) -> list[str] | None:
    """The kind schedule of the plan's object ``index`` (:data:`_KINDS_RULE`)."""
    kinds = cfg["grasp_kinds"]
    if cfg["synth"] == "v1":
        return None if kinds is None else list(kinds)
    kinds = list(SIM_GRASP_KINDS if kinds is None else kinds)
    if not kinds:
        raise GshoiError("preset grasp_kinds is an empty list: name at least one kind, or null for all")
    r = index % len(kinds)
    return kinds[r:] + kinds[:r]


def _check_kinds(cfg: dict) -> None:
    """Refuse unknown ``grasp_kinds`` before any object is built (the synthesiser would, per object)."""
    if cfg["grasp_kinds"] is None:
        return
    if cfg["synth"] == "sim":
        known: tuple[str, ...] = SIM_GRASP_KINDS
    else:
        from gshoi.data.grasps import GRASP_KINDS as known
    bad = [k for k in cfg["grasp_kinds"] if k not in known]
    if bad:
        raise GshoiError(
            f"preset grasp_kinds: unknown kind(s) {bad} for synth {cfg['synth']}; choose from {list(known)}"
        )


def _spec_name(spec: str | Callable) -> str:
    """``module:function`` of a synthesiser given as a string or a callable (for the manifest)."""
    if isinstance(spec, str):
        return spec
    return f"{getattr(spec, '__module__', '?')}:{getattr(spec, '__qualname__', type(spec).__name__)}"


def _factory_name(f: Callable | None) -> str | None:
    if f is None:
        return None
    return f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', type(f).__name__)}"


def _merge_done(writer: DatasetWriter, done: dict, timing: dict) -> None:
    oid = done["oid"]
    writer.objects[oid] = done["object"]
    writer.sequences.update(done["sequences"])
    timing["per_object_s"][oid] = done.get("timing", {})


def _run_phase1(
    todo: list[dict], writer: DatasetWriter, timing: dict, workers: int, progress: bool, deadline: Deadline
) -> tuple[dict, int, bool]:
    """Build the objects in ``todo`` (in-process or in a process pool) until done or ``deadline``.

    Returns ({oid: error}, objects built, stopped early). A new object starts only before the
    deadline, except the first (so every run makes progress); with workers, at most ``workers``
    objects are in flight, and those finish.
    """
    from tqdm import tqdm

    failures: dict[str, str] = {}
    built = 0
    bar = tqdm(total=len(todo), desc="objects", unit="obj", disable=not progress)

    def finish(job: dict, result: dict | None, exc: BaseException | None) -> None:
        nonlocal built
        if exc is not None:
            log.error("object %s failed: %s: %s", job["oid"], type(exc).__name__, exc)
            failures[job["oid"]] = f"{type(exc).__name__}: {exc}"
        else:
            writer.objects[job["oid"]] = result["object"]
            writer.sequences.update(result["sequences"])
            timing["per_object_s"][job["oid"]] = result["timing"]
            writer.write_manifest()
            built += 1
        bar.update(1)
        bar.set_postfix_str(job["oid"])

    queue = list(todo)
    if workers == 1 or len(todo) <= 1:
        while queue and (len(queue) == len(todo) or not deadline.expired()):  # ≥ 1 object per run
            job = queue.pop(0)
            try:
                res = _build_object(job)
            except Exception as exc:  # one object's failure must not lose the others
                finish(job, None, exc)
            else:
                finish(job, res, None)
    else:
        import multiprocessing as mp

        method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        with ProcessPoolExecutor(workers, mp_context=mp.get_context(method), initializer=_worker_init,
                                 initargs=(logging.getLogger().getEffectiveLevel(),)) as ex:  # fmt: skip
            futures: dict = {}
            while queue or futures:
                while (
                    queue and len(futures) < workers and (len(queue) == len(todo) or not deadline.expired())
                ):
                    job = queue.pop(0)
                    futures[ex.submit(_build_object, job)] = job
                if not futures:
                    break  # stopped with objects left in the queue
                finished, _ = wait(futures, timeout=1.0, return_when=FIRST_COMPLETED)
                for fut in finished:
                    exc = fut.exception()
                    finish(futures.pop(fut), None if exc else fut.result(), exc)
    bar.close()
    if queue:
        log.warning("stopping (%s): %d object(s) not started", deadline.reason, len(queue))
    return failures, built, bool(queue)


# -- phase 2: noise ---------------------------------------------------------------------------
def mpjpe_mm(a, b) -> float:
    """Mean keypoint distance (mm) between two [F, 21, 3] arrays."""
    return float(np.linalg.norm(np.asarray(a, np.float64) - np.asarray(b, np.float64), axis=-1).mean() * 1e3)


def _add_noise(writer: DatasetWriter, ncfg: dict, seed: int, *, progress: bool) -> dict[str, Any]:
    """PCA of the train GT poses, calibrated paper noise, noisy.npz (+ calibrated tracker.npz) per
    sequence."""
    import torch
    from tqdm import tqdm

    from gshoi.data.dataset import Dataset
    from gshoi.data.noise import (
        Occluder,
        PaperNoise,
        PosePCA,
        TrackerNoise,
        apply_noise,
        calibrate_pose_std,
        calibrate_tracker_scale,
    )
    from gshoi.data.track import PoseTrack

    root = writer.root
    sids = sorted(writer.sequences)
    if not sids:
        raise GshoiError("no grasp sequences were made (every grasp was rejected?): nothing to add noise to")
    gts = {sid: PoseTrack.load(root / "sequences" / sid / "gt.npz") for sid in sids}
    K = int(ncfg["pca_components"])
    fit_ids, source = [s for s in sids if writer.sequences[s]["split"] == "train"], "train"
    if sum(len(gts[s]) for s in fit_ids) <= K:
        log.warning(
            "the train split has too few frames for a %d-component pose PCA: fitting it on all splits", K
        )
        fit_ids, source = sids, "all splits (train too small)"
    fit_tracks = [gts[s] for s in fit_ids]
    pca = PosePCA.fit(np.concatenate([t.finger_pose for t in fit_tracks]), K)
    pca.save(root / "pca.npz")
    unit = ncfg["pose_unit"]
    common = {
        "trans_std": float(ncfg["trans_std"]), "rot_std": float(ncfg["rot_std"]),
        "target_mm": float(ncfg["target_mpjpe_mm"]), "n_frames": int(ncfg["calibration_frames"]),
        "seed": derive_seed(seed, "calibration") % 2**31,
    }  # fmt: skip
    shapes = np.stack([t.shape for t in fit_tracks])
    if not shapes.any():  # default hand: pass poses and no shape (the fast batched path)
        fit_poses: Any = torch.cat([t.pose for t in fit_tracks])
    else:  # calibrate_pose_std's per-frame-shape path breaks above 200 frames (noise.py): cap there
        fit_poses, common["n_frames"] = fit_tracks, min(common["n_frames"], 200)
    cal = calibrate_pose_std(fit_poses, pca, pose_unit=unit, **common)
    other = "whitened" if unit == "raw" else "raw"
    try:  # for the report only: what the other unit would need and what its 0.4 gives
        cal_other = calibrate_pose_std(fit_poses, pca, pose_unit=other, **common).to_dict()
    except GshoiError as exc:
        log.warning("pose noise in %s units could not be calibrated (reported as null): %s", other, exc)
        cal_other = {"error": str(exc), "nominal_mpjpe_mm": None}
    if ncfg.get("pose_std") is None:
        noise, std_source = cal.noise(pca), "calibrated"
    else:
        noise = PaperNoise(common["trans_std"], common["rot_std"], float(ncfg["pose_std"]), unit, pca)
        std_source = "preset"
    # Tracker noise: the object meshes (occlusion from TrackerNoise.camera) and one scale on its
    # error magnitudes, calibrated on the same GT tracks as the pose PCA to the stated MPJPE.
    tracker, t_cal, occluders = None, None, {}
    t_target, t_tol = float(ncfg["tracker_target_mpjpe_mm"]), float(ncfg["tracker_tolerance_mm"])
    if ncfg.get("tracker"):
        if ncfg.get("tracker_occlusion"):
            objects = Dataset(root, manifest={})  # only its mesh reader (objects/<oid>/mesh.obj)
            oids = sorted({writer.sequences[s]["object"] for s in sids})
            occluders = {oid: Occluder.of(objects.object_mesh(oid)) for oid in oids}
        t_seed = derive_seed(seed, "tracker-calibration") % 2**31
        meshes = [occluders.get(writer.sequences[s]["object"]) for s in fit_ids]
        try:
            tc = calibrate_tracker_scale(fit_tracks, meshes=meshes, target_mm=t_target, seed=t_seed)
            tracker, t_cal = tc.noise(), tc.to_dict()
        except GshoiError as exc:
            log.warning("tracker noise could not be calibrated (its defaults are used): %s", exc)
            t_cal, tracker = {"error": str(exc), "scale": 1.0}, TrackerNoise()
    errs: dict[str, dict[str, list[tuple[float, int]]]] = {"paper": {}, "tracker": {}}
    for sid in tqdm(sids, desc="noise", unit="seq", disable=not progress):
        gt, entry = gts[sid], writer.sequences[sid]
        d = root / "sequences" / sid
        ns = derive_seed(seed, sid, "paper")
        noisy = apply_noise(gt, noise, ns)
        noisy.save(d / "noisy.npz")
        e = mpjpe_mm(noisy.keypoints, gt.keypoints)
        entry.update(noise_seed=ns, noisy_mpjpe_mm=e, tracks=["gt", "noisy"])
        errs["paper"].setdefault(entry["split"], []).append((e, len(gt)))
        if tracker is not None:
            ts = derive_seed(seed, sid, "tracker")
            tr = apply_noise(gt, tracker, ts, mesh=occluders.get(entry["object"]))
            tr.save(d / "tracker.npz")
            e = mpjpe_mm(tr.keypoints, gt.keypoints)
            entry.update(tracker_seed=ts, tracker_mpjpe_mm=e)
            if "occluded" in tr.extras:
                entry["tracker_occluded_fraction"] = float(tr.extras["occluded"].mean())
            entry["tracks"].append("tracker")
            errs["tracker"].setdefault(entry["split"], []).append((e, len(gt)))
        else:
            (d / "tracker.npz").unlink(missing_ok=True)

    def achieved(per_split: dict[str, list[tuple[float, int]]]) -> dict[str, float]:
        def mean(pairs: list[tuple[float, int]]) -> float:
            return float(sum(e * n for e, n in pairs) / sum(n for _, n in pairs))

        out = {s: mean(v) for s, v in sorted(per_split.items())}
        return {**out, "all": mean([p for v in per_split.values() for p in v])} if out else {}

    def condition(target: float, tol: float, mm: dict[str, float], within: bool) -> dict[str, Any]:
        return dict(target_mpjpe_mm=target, tolerance_mm=tol, achieved_mpjpe_mm=mm, within_tolerance=within)

    paper_mm, tracker_mm = achieved(errs["paper"]), achieved(errs["tracker"])
    target, tol = float(ncfg["target_mpjpe_mm"]), float(ncfg["tolerance_mm"])
    ok = abs(paper_mm["all"] - target) <= tol
    t_ok = bool(tracker_mm) and abs(tracker_mm["all"] - t_target) <= t_tol
    (log.info if ok else log.warning)(
        "noisy input MPJPE %.2f mm (target %.1f ± %.1f); pose std %.4f (%s, %s)",
        paper_mm["all"], target, tol, noise.pose_std, unit, std_source,
    )  # fmt: skip
    if tracker is not None:
        (log.info if t_ok else log.warning)(
            "tracker input MPJPE %.2f mm (target %.1f ± %.1f); scale %.4f",
            tracker_mm["all"], t_target, t_tol, t_cal["scale"],
        )  # fmt: skip
        t_cal.update(**condition(t_target, t_tol, tracker_mm, t_ok), occlusion=bool(occluders))
    return {
        "paper": noise.to_dict(),
        "pose_std_source": std_source,
        "tracker": tracker.to_dict() if tracker is not None else None,
        "tracker_calibration": t_cal,
        "seed_rule": "noisy: apply_noise(gt, paper, derive_seed(seed, sid, 'paper')); "
        "tracker: apply_noise(gt, tracker, derive_seed(seed, sid, 'tracker'), mesh=objects/<oid>/mesh.obj)",
        "frame": "rigid noise drawn in the world frame, mapped to the object frame by the object's pose",
        "pca": {
            "file": "pca.npz",
            "digest": pca.digest(),
            "n_components": pca.n_components,
            "n_samples": pca.n_samples,
            "source": source,
            "sequences": len(fit_ids),
            "explained_variance_ratio": pca.explained_variance_ratio.tolist(),
        },
        "calibration": cal.to_dict(),
        "calibration_other_unit": cal_other,
        "nominal_pose_std_0.4_mpjpe_mm": {unit: cal.nominal_mpjpe_mm, other: cal_other["nominal_mpjpe_mm"]},
        "target_mpjpe_mm": target,
        "tolerance_mm": tol,
        "achieved_mpjpe_mm": paper_mm,
        "within_tolerance": bool(ok),
        "conditions": {
            "paper": condition(target, tol, paper_mm, bool(ok)),
            "tracker": None if tracker is None else condition(t_target, t_tol, tracker_mm, t_ok),
        },
    }
