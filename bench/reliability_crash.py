"""Crash-resume reliability: ``gshoi dataset make`` and ``gshoi train`` are killed (SIGKILL) at
random, seeded moments, resumed, and compared with an uninterrupted run. Prints one JSON object.

    python bench/reliability_crash.py [--quick] [--seed 0] [--only dataset|train] [--keep DIR]

Each *run* starts the command in a subprocess (its own session), kills the whole process group
1-3 times, then reruns it to completion. Each kill falls at a seeded random moment: mostly at a
random point of progress beyond what the killed runs had reached (a number of files in the
dataset directory, a logged training step) plus a random fraction of one unit of work, so that
every kill interrupts real work whatever the machine's speed; sometimes during start-up. The
final result must equal the uninterrupted run's bit for bit:

* dataset: every file of the dataset directory (PLYs, meshes, pose tracks, pca.npz) by content
  hash, the JSON files (manifest, meta.json, done markers) with their timing fields removed, and
  no temporary file left anywhere;
* train: every tensor of model.safetensors and train_state.safetensors (weights, EMA, optimizer),
  config.json / state.json / log.jsonl without their wall times.

Per command the report gives ``runs``, ``kills`` (kills that hit a running process), ``resumed_ok``
(runs whose final rerun exited 0), ``identical`` (runs equal to the reference),
``frames_or_steps_lost`` (summed over runs: frames of reference sequences missing or different in
the final dataset; training steps short of the reference), ``max_resume_s`` (the longest final
rerun, launch to exit), ``reference_s`` and ``reference_startup_s`` (launch to first output) of
the uninterrupted run, ``reference_reproducible`` (a second uninterrupted run equals the first),
``leftover_temp_files``, ``steps_redone_max`` (train: steps computed again after a kill). The
first two runs begin with a SIGTERM as soon as the command has made progress (``sigterm_stops``;
``sigterm_exit3``: those that stopped cleanly with exit 3 and ``gshoi: stopped:``), and
``clean_stops`` holds one more SIGTERM run and one ``--max-seconds 0`` run, each resumed and compared.

Settings: the dataset is the tiny test preset (200 Gaussians, 5 fit iterations) of two families
(mallet, capsule) with two sequences each and the real grasp synthesiser, odd runs with
``--workers 2`` (``--quick``: box and torus with a seeded stand-in synthesiser from
tests/helpers.py, as the CI test); MuJoCo's grasp filter is off (``--no-sim-filter``) to keep
runs short. Training uses a tiny network (width 32, one layer, dropout 0.1, so torch's global RNG
matters) on seeded cache files, 600 steps (``--quick``: 300), a checkpoint every 10 steps. The CI
subset is tests/core/data/test_dataset_crash.py and tests/core/diffusion/test_train_crash.py,
which call :func:`crash_dataset` and :func:`crash_train` with one run each.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: JSON fields that hold wall times (or depend on them) and so differ between equal runs.
VOLATILE = frozenset(
    {"timings", "timing", "time_s", "time_gt_s", "build_s", "saved_at", "wall_time_s", "step_time_s"}
)
TINY_PRESET = {
    "base": "small",
    "synth": "v1",  # the builder's machinery on the v1 synthesiser (the fake replaces its GRASP_FN)
    "fit": {"num_gaussians": 200, "iters": 5, "image_size": 32, "views": 8},
    "noise": {"calibration_frames": 300},
}
TINY_NET = ["--width", "32", "--layers", "1", "--heads", "2", "--ff", "64", "--anchor-width", "16"]
#: Runs ``gshoi`` with the stand-in grasp synthesiser (tests/helpers.py:fake_grasps).
FAKE_DRIVER = (
    "import sys; import gshoi.data.build as b; b.GRASP_FN = 'helpers:fake_grasps'; "
    "from gshoi.cli.main import main; sys.exit(main(sys.argv[1:]))"
)


# -- processes --------------------------------------------------------------------------------
@dataclass
class Invocation:
    rc: int | None
    wall_s: float
    killed: bool  # a signal was sent while the process was running
    first_output_s: float | None = None  # when ``watch`` first existed


def env_for(fake: bool = False) -> dict[str, str]:
    """The environment of the child commands: this checkout first on PYTHONPATH, one thread."""
    paths = [str(REPO)] + ([str(REPO / "tests")] if fake else [])
    old = os.environ.get("PYTHONPATH")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths + ([old] if old else [])))
    env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONHASHSEED="0")
    return env


def launch(
    argv: list[str],
    env: dict,
    log: Path,
    kill_after: float | None = None,
    sig: int = signal.SIGKILL,
    when=None,
    jitter: float = 0.0,
    watch: Path | None = None,
    timeout: float = 900.0,
) -> Invocation:
    """Run ``argv`` in its own process group; send ``sig`` to the group ``kill_after`` seconds after
    the launch, or ``jitter`` seconds after ``when()`` first is true, if it is still running then."""
    t0 = time.perf_counter()
    with open(log, "ab") as fh:
        fh.write(f"\n$ {' '.join(argv[-12:])} (kill_after={kill_after}, sig={sig})\n".encode())
        fh.flush()
        p = subprocess.Popen(argv, env=env, stdout=fh, stderr=fh, start_new_session=True, cwd=str(REPO))
        try:
            rc, killed, seen = _supervise(p, t0, kill_after, sig, when, jitter, watch, timeout)
        except BaseException:  # the benchmark itself is interrupted: take the child down with it
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            raise
    return Invocation(rc, time.perf_counter() - t0, killed, seen)


def _supervise(p, t0, kill_after, sig, when, jitter, watch, timeout) -> tuple[int, bool, float | None]:
    """Poll ``p`` every 10 ms until it exits; send the signal as :func:`launch` says."""
    killed, seen, fire_at = False, None, kill_after
    while p.poll() is None:
        t = time.perf_counter() - t0
        if watch is not None and seen is None and watch.exists():
            seen = t
        if when is not None and fire_at is None and when():
            fire_at = t + jitter
        if fire_at is not None and t >= fire_at:
            os.killpg(p.pid, sig)
            killed = True
            break
        if t > timeout:
            os.killpg(p.pid, signal.SIGKILL)
            break
        time.sleep(0.01)
    rc = p.wait()
    if killed and sig == signal.SIGKILL:
        _reap_group(p.pid)
    return rc, killed, seen


def _reap_group(pgid: int, wait_s: float = 5.0) -> None:
    """Wait until no process of the killed group is left (forkserver workers die with it)."""
    end = time.monotonic() + wait_s
    while time.monotonic() < end:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return
        time.sleep(0.02)


# -- comparisons ------------------------------------------------------------------------------
def normalise(obj, subst: dict[str, str] | None = None):
    """``obj`` without :data:`VOLATILE` keys, paths in ``subst`` replaced by their labels and the
    ``--workers N`` of recorded command lines by ``--workers W`` (it does not change the result)."""
    if isinstance(obj, dict):
        return {k: normalise(v, subst) for k, v in obj.items() if k not in VOLATILE}
    if isinstance(obj, list):
        return [normalise(v, subst) for v in obj]
    if isinstance(obj, str):
        for old, new in (subst or {}).items():
            obj = obj.replace(old, new)
        obj = re.sub(r"--workers \d+", "--workers W", obj)
    return obj


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def dataset_state(root: Path) -> tuple[dict[str, object], list[str]]:
    """{relative path: content hash, or normalised JSON}, and the temporary files found."""
    from gshoi.io import is_temp

    out: dict[str, object] = {}
    temps: list[str] = []
    subst = {str(root): "<OUT>"}
    for p in sorted(root.rglob("*")):
        if not p.is_file():
            continue
        rel = p.relative_to(root).as_posix()
        if is_temp(p):
            temps.append(rel)
        elif p.suffix == ".json" or p.name == "done":
            out[rel] = normalise(json.loads(p.read_text()), subst)
        else:
            out[rel] = _sha(p)
    return out, temps


def tensor_hashes(path: Path) -> dict[str, str]:
    """{tensor name: hash of dtype, shape and bytes}: equal iff the tensors are bit-identical."""
    from safetensors.numpy import load_file

    return {
        k: hashlib.sha256(f"{v.dtype}{v.shape}".encode() + v.tobytes()).hexdigest()
        for k, v in sorted(load_file(str(path)).items())
    }


def checkpoint_state(d: Path) -> tuple[dict[str, object], list[str]]:
    """The comparable content of a training checkpoint directory, and its temporary files."""
    from gshoi.io import is_temp

    subst = {str(d): "<OUT>"}
    out: dict[str, object] = {}
    for name in ("model.safetensors", "train_state.safetensors"):
        out[name] = tensor_hashes(d / name) if (d / name).is_file() else None
    for name in ("config.json", "state.json"):
        out[name] = normalise(json.loads((d / name).read_text()), subst) if (d / name).is_file() else None
    log = d / "log.jsonl"
    out["log.jsonl"] = (
        [normalise(json.loads(x)) for x in log.read_text().splitlines()] if log.is_file() else None
    )
    return out, [p.name for p in d.iterdir() if is_temp(p)]


def differences(a: dict, b: dict) -> list[str]:
    """Keys whose values differ (or exist on one side only)."""
    return sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))


# -- dataset make -----------------------------------------------------------------------------
@dataclass
class DatasetSetup:
    fake: bool
    families: list[str]
    sequences: int
    workers: int = 1
    seed: int = 0

    def argv(
        self, out: Path, preset: Path, extra: tuple[str, ...] = (), workers: int | None = None
    ) -> list[str]:
        args = ["dataset", "make", "--out", str(out), "--preset", str(preset), "--families", *self.families,
                "--sequences-per-object", str(self.sequences), "--no-sim-filter", "--quiet",
                "--seed", str(self.seed), "--workers", str(workers or self.workers), *extra]  # fmt: skip
        head = [sys.executable, "-c", FAKE_DRIVER] if self.fake else [sys.executable, "-m", "gshoi.cli"]
        return head + args


def _frames(manifest: dict) -> dict[str, int]:
    return {sid: int(e.get("frames", 0)) for sid, e in manifest.get("sequences", {}).items()}


def dataset_lost_frames(ref: dict, got: dict, ref_manifest: dict) -> int:
    """Frames of reference sequences whose track files are missing or differ in ``got``."""
    lost = 0
    for sid, n in _frames(ref_manifest).items():
        keys = [k for k in ref if k.startswith(f"sequences/{sid}/")]
        if any(ref[k] != got.get(k) for k in keys):
            lost += n
    return lost


def crash_dataset(
    work: Path,
    setup: DatasetSetup,
    *,
    runs: int,
    kills: tuple[int, int] = (1, 3),
    seed: int = 0,
    clean_stops: tuple[str, ...] = ("sigterm", "max_seconds"),
    reference_twice: bool = False,
    sigterm_first: int = 0,
    alternate_workers: bool = False,
) -> dict:
    """Kill/resume runs of ``gshoi dataset make`` in ``work``; the report (module docstring).
    ``alternate_workers``: odd runs build with ``--workers 2`` (the process pool is killed too)."""
    import yaml

    work.mkdir(parents=True, exist_ok=True)
    preset = work / "tiny.yaml"
    preset.write_text(yaml.safe_dump(TINY_PRESET))
    env, log = env_for(setup.fake), work / "log.txt"
    ref_dir = work / "reference"
    inv = launch(setup.argv(ref_dir, preset), env, log, watch=ref_dir / "manifest.json")
    if inv.rc != 0:
        raise RuntimeError(f"the uninterrupted dataset build failed (rc {inv.rc}); see {log}")
    ref_s, work_s = inv.wall_s, inv.first_output_s or 0.0  # start-up ends with the first output
    ref, _ = dataset_state(ref_dir)
    unit_s = (ref_s - work_s) / max(len(ref), 1)  # the time per file written
    ref_manifest = json.loads((ref_dir / "manifest.json").read_text())
    report = _new_report(ref_s, work_s)
    report.update(reference_frames=sum(_frames(ref_manifest).values()))
    if reference_twice:
        again = work / "reference2"
        launch(setup.argv(again, preset), env, log)
        report["reference_reproducible"] = dataset_state(again)[0] == ref
        shutil.rmtree(again, ignore_errors=True)
    rng = random.Random(seed)
    for r in range(runs):
        out = work / f"run{r:02d}"
        n_kill = rng.randint(*kills)
        workers = 2 if alternate_workers and r % 2 else setup.workers
        report["runs_with_workers_2"] = report.get("runs_with_workers_2", 0) + (workers == 2)
        if r < sigterm_first:
            argv = setup.argv(out, preset, workers=workers)
            _sigterm_stop(report, argv, env, log, lambda o=out: _count_files(o))
        for _ in range(n_kill):
            plan = kill_plan(
                rng, lambda o=out: _count_files(o), _count_files(out), len(ref) + 1, work_s, unit_s
            )
            inv = launch(setup.argv(out, preset, workers=workers), env, log, **plan)
            report["kills"] += inv.killed
            if not inv.killed:
                break
        final = launch(setup.argv(out, preset, workers=workers), env, log)
        _score(
            report,
            r,
            final,
            *dataset_state(out),
            ref,
            lambda got: dataset_lost_frames(ref, got, ref_manifest),
        )
        report["runs"] += 1
        if not report["failures"] or report["failures"][-1]["run"] != r:
            shutil.rmtree(out, ignore_errors=True)
    if clean_stops:
        report["clean_stops"] = _clean_stops(
            clean_stops, work, lambda o, x=(): setup.argv(o, preset, x), env, log, ref,
            marker="manifest.json", state=dataset_state,
        )  # fmt: skip
    return report


def kill_plan(rng: random.Random, progress, now: float, total: float, work_s: float, unit_s: float) -> dict:
    """Where to kill the next invocation: with probability 0.15 (or when no progress is left) at a
    random moment of its start-up, else at a random progress point beyond ``now`` (``progress()``
    reaching a target drawn in (now, total)) plus a random fraction of one unit of work."""
    if rng.random() < 0.15 or now + 1 >= total:
        return {"kill_after": rng.uniform(0.0, work_s)}
    target = rng.uniform(now + 1, total)
    return {"when": lambda: progress() >= target, "jitter": rng.uniform(0.0, unit_s)}


def _count_files(root: Path) -> int:
    from gshoi.io import is_temp

    return sum(1 for p in root.rglob("*") if p.is_file() and not is_temp(p)) if root.is_dir() else 0


def _logged_step(out: Path) -> int:
    return max((json.loads(x).get("step", 0) for x in _lines(out / "log.jsonl")), default=0)


def _new_report(ref_s: float, work_s: float) -> dict:
    counts = dict.fromkeys(("runs", "kills", "resumed_ok", "identical", "frames_or_steps_lost"), 0)
    times = {"max_resume_s": 0.0, "reference_s": round(ref_s, 2), "reference_startup_s": round(work_s, 2)}
    return {**counts, **times, "leftover_temp_files": 0, "failures": []}


def _score(report: dict, r: int, final: Invocation, got: dict, temps: list, ref: dict, lost_fn) -> None:
    ok = final.rc == 0
    same = ok and got == ref and not temps
    report["resumed_ok"] += ok
    report["identical"] += same
    report["leftover_temp_files"] += len(temps)
    report["max_resume_s"] = round(max(report["max_resume_s"], final.wall_s), 2)
    report["frames_or_steps_lost"] += lost_fn(got)
    if not same:
        report["failures"].append({"run": r, "rc": final.rc, "differs": differences(got, ref)[:10],
                                   "temps": temps[:5]})  # fmt: skip


def _sigterm_stop(report: dict, argv: list[str], env, log: Path, progress) -> None:
    """Interrupt a run by SIGTERM as soon as it has made progress: it must stop cleanly (exit 3)."""
    now = progress()
    inv = launch(argv, env, log, sig=signal.SIGTERM, when=lambda: progress() > now)
    tail = log.read_text(errors="replace").rsplit("\n$ ", 1)[-1]
    report["sigterm_stops"] = report.get("sigterm_stops", 0) + 1
    report["sigterm_exit3"] = report.get("sigterm_exit3", 0) + (inv.rc == 3 and "gshoi: stopped:" in tail)


def _clean_stops(which, work: Path, argv_fn, env, log, ref, *, marker: str, state) -> dict:
    """The ``which`` clean stops ("sigterm": once ``marker`` exists in the output, "max_seconds":
    ``--max-seconds 0``), each resumed and compared with the reference."""
    stops = {}
    if "sigterm" in which:
        out = work / "sigterm"
        stops["sigterm"] = _clean_stop(out, argv_fn, env, log, ref, when=(out / marker).is_file, state=state)
    if "max_seconds" in which:
        stops["max_seconds"] = _clean_stop(
            work / "maxsec", argv_fn, env, log, ref, max_seconds=0.0, state=state
        )
    return stops


def _clean_stop(out: Path, argv_fn, env, log, ref, *, state, when=None, max_seconds=None) -> dict:
    """One run stopped cleanly (SIGTERM once ``when()``, or --max-seconds): exit 3 and a message,
    then resumed to the reference."""
    if max_seconds is not None:
        inv = launch(argv_fn(out, ("--max-seconds", str(max_seconds))), env, log)
    else:
        inv = launch(argv_fn(out), env, log, sig=signal.SIGTERM, when=when)
    text = log.read_text(errors="replace")
    stopped = inv.rc == 3 and "gshoi: stopped:" in text.rsplit("\n$ ", 1)[-1]
    final = launch(argv_fn(out), env, log)
    got, temps = state(out)
    res = {"exit_code": inv.rc, "stop_s": round(inv.wall_s, 2), "stopped_cleanly": bool(stopped),
           "resumed_ok": final.rc == 0, "identical": final.rc == 0 and got == ref and not temps}  # fmt: skip
    if res["identical"]:
        shutil.rmtree(out, ignore_errors=True)
    else:
        res["differs"] = differences(got, ref)[:10]
    return res


# -- train ------------------------------------------------------------------------------------
@dataclass
class TrainSetup:
    steps: int = 400
    ckpt_every: int = 10
    seed: int = 0
    windows: int = 24

    def argv(self, out: Path, data: Path, extra: tuple[str, ...] = ()) -> list[str]:
        return [sys.executable, "-m", "gshoi.cli", "train", "--noise", "none",
                "--train-cache", str(data / "train.safetensors"),
                "--val-cache", str(data / "val.safetensors"), "--out", str(out), "--steps", str(self.steps),
                "--batch", "8", "--lr", "1e-3", "--warmup", "20", "--ckpt-every", str(self.ckpt_every),
                "--val-every", "50", "--log-every", "10", "--val-windows", "8", "--T", "100",
                "--dropout", "0.1", "--threads", "1", "--device", "cpu", "--no-progress",
                "--seed", str(self.seed), *TINY_NET, *extra]  # fmt: skip

    def write_data(self, data: Path) -> None:
        """Seeded smooth windows [N, 4, 21, 3, 4] (the shapes of the diffusion tests)."""
        import torch
        from safetensors.torch import save_file

        data.mkdir(parents=True, exist_ok=True)
        g = torch.Generator().manual_seed(self.seed)
        f = torch.linspace(0, 1, 4).reshape(1, 4, 1, 1, 1)
        for name, n in (("train", self.windows), ("val", 8)):
            base, drift = torch.randn(n, 1, 21, 3, 4, generator=g), torch.randn(n, 1, 21, 3, 4, generator=g)
            save_file(
                {"x": (2.0 + 3.0 * (base + 0.3 * f * drift)).contiguous()}, str(data / f"{name}.safetensors")
            )


def _ckpt_step(d: Path) -> int:
    try:
        return int(json.loads((d / "config.json").read_text())["step"])
    except (OSError, ValueError, KeyError):
        return 0


def crash_train(
    work: Path,
    setup: TrainSetup,
    *,
    runs: int,
    kills: tuple[int, int] = (1, 3),
    seed: int = 0,
    clean_stops: tuple[str, ...] = ("sigterm", "max_seconds"),
    reference_twice: bool = False,
    sigterm_first: int = 0,
) -> dict:
    """Kill/resume runs of ``gshoi train`` in ``work``; the report (module docstring)."""
    work.mkdir(parents=True, exist_ok=True)
    data = work / "data"
    setup.write_data(data)
    env, log = env_for(), work / "log.txt"
    ref_dir = work / "reference"
    inv = launch(setup.argv(ref_dir, data), env, log, watch=ref_dir)
    if inv.rc != 0:
        raise RuntimeError(f"the uninterrupted training failed (rc {inv.rc}); see {log}")
    ref_s, work_s = inv.wall_s, inv.first_output_s or 0.0  # start-up ends with the first output
    unit_s = (ref_s - work_s) / setup.steps * 10  # the time between two log records
    ref, _ = checkpoint_state(ref_dir)
    report = _new_report(ref_s, work_s)
    report.update(reference_steps=setup.steps, steps_redone_max=0)
    if reference_twice:
        launch(setup.argv(work / "reference2", data), env, log)
        report["reference_reproducible"] = checkpoint_state(work / "reference2")[0] == ref
        shutil.rmtree(work / "reference2", ignore_errors=True)
    rng = random.Random(seed + 1)
    for r in range(runs):
        out = work / f"run{r:02d}"
        if r < sigterm_first:
            _sigterm_stop(report, setup.argv(out, data), env, log, lambda o=out: _logged_step(o))
        for _ in range(rng.randint(*kills)):
            plan = kill_plan(
                rng, lambda o=out: _logged_step(o), _logged_step(out), setup.steps, work_s, unit_s
            )
            inv = launch(setup.argv(out, data), env, log, **plan)
            report["kills"] += inv.killed
            if not inv.killed:
                break
            report["steps_redone_max"] = max(report["steps_redone_max"], _logged_step(out) - _ckpt_step(out))
        final = launch(setup.argv(out, data), env, log)
        lost = setup.steps - _ckpt_step(out)
        _score(report, r, final, *checkpoint_state(out), ref, lambda got, lost=lost: lost)
        report["runs"] += 1
        if not report["failures"] or report["failures"][-1]["run"] != r:
            shutil.rmtree(out, ignore_errors=True)
    if clean_stops:
        report["clean_stops"] = _clean_stops(
            clean_stops, work, lambda o, x=(): setup.argv(o, data, x), env, log, ref,
            marker="log.jsonl", state=checkpoint_state,
        )  # fmt: skip
    return report


def _lines(path: Path) -> list[str]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            json.loads(line)
        except json.JSONDecodeError:
            continue
        out.append(line)
    return out


# -- the benchmark ----------------------------------------------------------------------------
def run(full: bool = True, seed: int = 0, only: str | None = None, keep: str | Path | None = None) -> dict:
    """Both commands' kill/resume reports; ``full``: 20 runs each with the real grasp synthesiser."""
    t0 = time.perf_counter()
    tmp = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="gshoi-crash-"))
    res: dict = {"full": full, "seed": seed}
    try:
        if only in (None, "dataset"):
            if full:
                setup = DatasetSetup(fake=False, families=["mallet", "capsule"], sequences=2, seed=seed)
            else:
                setup = DatasetSetup(fake=True, families=["box", "torus"], sequences=2, seed=seed)
            kills = (1, 3) if full else (2, 2)
            rep = crash_dataset(tmp / "dataset", setup, runs=20 if full else 2, kills=kills, seed=seed,
                                reference_twice=full, sigterm_first=2, alternate_workers=full)  # fmt: skip
            rep["setup"] = {"families": setup.families, "sequences_per_object": setup.sequences,
                            "grasps": "stand-in" if setup.fake else "real", "sim_filter": False}  # fmt: skip
            res["dataset_make"] = rep
        if only in (None, "train"):
            tsetup = TrainSetup(steps=600 if full else 300, seed=seed)
            kills = (1, 3) if full else (2, 2)
            rep = crash_train(tmp / "train", tsetup, runs=20 if full else 2, kills=kills, seed=seed,
                              reference_twice=full, sigterm_first=2)  # fmt: skip
            rep["setup"] = {"steps": tsetup.steps, "ckpt_every": tsetup.ckpt_every, "dropout": 0.1}
            res["train"] = rep
    finally:
        if not keep:
            shutil.rmtree(tmp, ignore_errors=True)
    res["total_s"] = round(time.perf_counter() - t0, 1)
    return res


def main() -> None:
    from gshoi.versions import with_versions

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the CI subset (2 runs each, stand-in grasps)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", choices=("dataset", "train"), default=None)
    ap.add_argument("--keep", default=None, help="work in this directory and keep it")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # a stopped benchmark kills its child first
    res = run(full=not args.quick, seed=args.seed, only=args.only, keep=args.keep)
    res["command"] = " ".join(["python", *sys.argv])
    print(json.dumps(with_versions(res), indent=1))


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    main()
