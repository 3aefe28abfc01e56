"""Generating inputs from seeds and running a loader on each, with time and memory guards."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import signal
import tempfile
import threading
import time
import tracemalloc
import warnings
import zlib
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import GshoiError
from gshoi.testing.fuzz.base import RATIO_MIN_BYTES, Outcome, Rng, Sample, Target, check_message
from gshoi.testing.fuzz.formats import FORMAT_MUTATORS
from gshoi.testing.fuzz.mutators import BYTE_MUTATORS, insert_bytes


# ============================================================================ generation
def file_seeds(paths: Iterable[str | Path], name: str | None = None) -> Callable[[], list[Sample]]:
    """Seeds from existing files: one single-file sample each (named ``name`` or the file's name)."""
    paths = [Path(p) for p in paths]

    def seeds() -> list[Sample]:
        return [
            Sample({name or p.name: p.read_bytes()}, entry=name or p.name, how=f"seed {p.name}")
            for p in paths
        ]

    return seeds


def _mutate(sample: Sample, target: Target, rng: Rng) -> Sample:
    names = sorted(sample.files)
    # Prefer the entry file; directories: any member.
    name = sample.entry if sample.entry and rng.random() < 0.9 else names[int(rng.integers(len(names)))]
    data = sample.files[name]
    suffix = Path(name).suffix.lower()
    structured = tuple(FORMAT_MUTATORS.get(suffix, ())) + tuple(target.mutators.get(suffix, ()))
    if len(names) > 1 and not sample.entry and rng.random() < 0.03:
        files = dict(sample.files)
        del files[name]
        how = f"{sample.how} | delete {name}"
        return dataclasses.replace(sample, files=files, how=how, field=None, edits=sample.edits + 1)
    edit = None
    if structured and rng.random() < 0.6:
        m = structured[int(rng.integers(len(structured)))]
        try:
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                edit = m(data, rng)
        except Exception:  # an earlier edit broke the structure this mutator expects
            edit = None
    if edit is None:
        m = BYTE_MUTATORS[int(rng.integers(len(BYTE_MUTATORS)))]
        edit = m(data, rng)
    if edit is None:
        edit = insert_bytes(data, rng)
    new, how, fld = edit
    files = dict(sample.files)
    files[name] = new
    return Sample(
        files,
        sample.entry,
        f"{sample.how} | {name}: {how}",
        fld if not sample.edits else None,
        sample.edits + 1,
    )


def generate(target: Target, n: int, seed: int = 0) -> Iterable[Sample]:
    """``n`` inputs for ``target``: its seeds first, then seeded mutations (1–3 stacked edits)."""
    seeds = list(target.seeds())
    if not seeds:
        raise ValueError(f"fuzz target {target.name!r} has no seeds")
    rng = np.random.default_rng([seed, zlib.crc32(target.name.encode())])
    for i in range(n):
        s = seeds[i % len(seeds)]
        if i < len(seeds):
            yield s
            continue
        s = dataclasses.replace(s, how=f"[{s.how}]")
        for _ in range(1 + int(rng.choice([0, 0, 0, 0, 0, 0, 0, 1, 1, 2]))):
            s = _mutate(s, target, rng)
        yield s


# ============================================================================ the runner
class _Invalid(Exception):
    """The validator rejected what the loader returned."""


class FuzzTimeout(BaseException):
    """Raised in the main thread when an input exceeds its time budget."""


def _rss_kib(field_name: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field_name + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class _MemoryGuard:
    """A thread that stops an input whose resident memory grows past a hard limit (SIGALRM to the
    main thread), so that one runaway input cannot take the machine down before it is measured."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._limit_kib: int | None = None
        self.tripped = False
        self._thread = threading.Thread(target=self._run, daemon=True, name="fuzz-memory-guard")
        self._thread.start()

    def arm(self, limit_bytes: float) -> None:
        rss = _rss_kib("VmRSS")
        with self._lock:
            self.tripped = False
            self._limit_kib = None if rss is None else rss + int(limit_bytes // 1024)

    def disarm(self) -> None:
        with self._lock:
            self._limit_kib = None

    def _run(self) -> None:
        while True:
            time.sleep(0.02)
            with self._lock:
                if self._limit_kib is None:
                    continue
                rss = _rss_kib("VmRSS")
                if rss is not None and rss > self._limit_kib:
                    self.tripped, self._limit_kib = True, None
                    signal.pthread_kill(threading.main_thread().ident, signal.SIGALRM)


_GUARD: _MemoryGuard | None = None


@contextlib.contextmanager
def _alarm(seconds: float, memory_limit: float):
    """SIGALRM → FuzzTimeout after ``seconds`` or when the resident set grows by ``memory_limit``
    bytes (main thread on POSIX; elsewhere the input is only timed and measured)."""
    global _GUARD
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable:
        yield None
        return

    def handler(signum, frame):
        raise FuzzTimeout(f"over {seconds} s")

    old = signal.signal(signal.SIGALRM, handler)
    if _GUARD is None:
        _GUARD = _MemoryGuard()
    _GUARD.arm(memory_limit)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield _GUARD
    finally:
        _GUARD.disarm()
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _peak(tracing: bool, base: int, rss0: int | None) -> int:
    """Bytes allocated at the peak since the input started: tracemalloc's and the resident set's."""
    peak = tracemalloc.get_traced_memory()[1] - base if tracing else 0
    if rss0 is not None:
        hwm = _rss_kib("VmHWM")
        if hwm is not None:
            peak = max(peak, (hwm - rss0) * 1024)
    return int(peak)


def _write(sample: Sample, root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for rel, data in sample.files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return root / sample.entry if sample.entry else root


def run_one(
    target: Target,
    sample: Sample,
    workdir: Path,
    *,
    budget_s: float | None = None,
    alloc_floor: int = 64 << 20,
    alloc_factor: float = 50.0,
) -> Outcome:
    """Load one input and classify it (module docstring).

    Traces Python and numpy allocations with ``tracemalloc`` (started here, and stopped again, when
    the caller is not already tracing), since the resident-set measure needs
    ``/proc/self/clear_refs``, which containers often refuse.
    """
    if not tracemalloc.is_tracing():
        tracemalloc.start()
        try:
            return run_one(
                target,
                sample,
                workdir,
                budget_s=budget_s,
                alloc_floor=alloc_floor,
                alloc_factor=alloc_factor,
            )
        finally:
            tracemalloc.stop()
    budget = target.budget_s if budget_s is None else budget_s
    root = Path(tempfile.mkdtemp(prefix=f"{target.name}-", dir=workdir))
    path = _write(sample, root)
    out = Outcome("ok", sample.how, sample.size)
    rss0 = _rss_kib("VmRSS") if _reset_hwm() else None
    tracing, base = tracemalloc.is_tracing(), 0
    if tracing:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
    result = None
    peak_at_load: int | None = None
    limit = max(alloc_floor, alloc_factor * sample.size)
    guard = None
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            try:
                with _alarm(budget, max(4 * limit, 1 << 30)) as guard:
                    try:
                        result = target.load(path)
                    finally:  # the loader's cost only, not the validator's
                        peak_at_load = _peak(tracing, base, rss0)
                        out.seconds = time.perf_counter() - t0
                    if target.validate is not None:
                        try:
                            target.validate(result)
                        except Exception as exc:
                            raise _Invalid(f"{type(exc).__name__}: {exc}") from exc
            except _Invalid as exc:
                out.kind, out.error, out.message = "failure", "invalid result", str(exc)[:4000]
                out.problem = "the loader returned data the validator rejects"
            except FuzzTimeout:
                if guard is not None and guard.tripped:
                    out.kind, out.problem = (
                        "failure",
                        f"stopped: resident memory grew past {4 * limit:.3g} bytes",
                    )
                else:
                    out.kind, out.problem = "failure", f"timeout (over {budget} s)"
            except GshoiError as exc:
                out.kind, out.error, out.message = "refused", type(exc).__name__, str(exc)[:4000]
                why = check_message(str(exc), path, sample.field)
                if why:
                    out.kind, out.problem = "failure", why
            except (Exception, RecursionError, MemoryError) as exc:
                out.kind, out.error = "failure", type(exc).__name__
                out.message = str(exc)[:4000]
                out.problem = "not a GshoiError"
            numpy_warnings = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    finally:
        if peak_at_load is None:  # stopped before the loader returned (timeout, memory guard)
            peak_at_load = _peak(tracing, base, rss0)
            out.seconds = time.perf_counter() - t0
        out.peak_bytes = peak_at_load
        del result
        shutil.rmtree(root, ignore_errors=True)
    if out.kind != "failure":
        if out.peak_bytes > limit:
            out.kind, out.problem = (
                "failure",
                f"allocated {out.peak_bytes >> 20} MiB (limit {int(limit) >> 20} MiB)",
            )
        elif out.seconds > budget:
            out.kind, out.problem = "failure", f"took {out.seconds:.2f} s (budget {budget} s)"
        elif numpy_warnings:
            w = numpy_warnings[0]
            out.kind, out.problem = (
                "failure",
                f"RuntimeWarning: {w.message} ({Path(w.filename).name}:{w.lineno})",
            )
    return out


def run_target(
    target: Target,
    n: int,
    seed: int = 0,
    *,
    workdir: str | Path | None = None,
    keep: int = 20,
    **limits: Any,
) -> dict:
    """Generate ``n`` inputs for ``target``, run each (:func:`run_one`): the per-loader counts.

    Returns ``{"inputs", "ok", "refused", "failures", "worst_peak_alloc_ratio", "peak_alloc_bytes",
    "slowest_s", "seconds", "failed": [first ``keep`` failures], ...}``; the ratio is the peak
    allocation over the input's bytes, counting inputs smaller than :data:`RATIO_MIN_BYTES` as that
    size (fixed per-call costs would dominate tiny files). Seeds that do not load ``ok`` are
    failures too. Runs the seeds once untimed first (warm-up: imports, caches).
    """
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    own = workdir is None
    wd = Path(tempfile.mkdtemp(prefix="gshoi-fuzz-")) if own else Path(workdir)
    counts = {"ok": 0, "refused": 0, "failure": 0}
    failed: list[dict] = []
    worst, peak_max, slowest = 0.0, 0, 0.0
    worst_how = slowest_how = ""
    t0 = time.perf_counter()
    try:
        for s in target.seeds():  # warm-up
            with contextlib.suppress(Exception):
                _write(s, wd / "warm")
                target.load(wd / "warm" / s.entry if s.entry else wd / "warm")
            shutil.rmtree(wd / "warm", ignore_errors=True)
        n_seeds = len(target.seeds())
        for i, s in enumerate(generate(target, n, seed)):
            o = run_one(target, s, wd, **limits)
            if i < n_seeds and o.kind != "ok":
                o.kind, o.problem = "failure", f"seed did not load: {o.problem or o.message}"
            counts[o.kind] += 1
            ratio = o.peak_bytes / max(o.size, RATIO_MIN_BYTES)
            if ratio > worst:
                worst, worst_how = ratio, f"{o.how} ({o.size} bytes, peak {o.peak_bytes} bytes)"
            peak_max = max(peak_max, o.peak_bytes)
            if o.seconds > slowest:
                slowest, slowest_how = o.seconds, o.how
            if o.kind == "failure" and len(failed) < keep:
                failed.append(o.to_dict())
    finally:
        if started:
            tracemalloc.stop()
        if own:
            shutil.rmtree(wd, ignore_errors=True)
    return {
        "inputs": sum(counts.values()),
        "ok": counts["ok"],
        "refused": counts["refused"],
        "failures": counts["failure"],
        "worst_peak_alloc_ratio": round(worst, 2),
        "peak_alloc_bytes": peak_max,
        "slowest_s": round(slowest, 4),
        "seconds": round(time.perf_counter() - t0, 2),
        "worst_alloc_input": worst_how,
        "slowest_input": slowest_how,
        "failed": failed,
    }


def summarize(stats: dict) -> str:
    """A readable list of a run's failures (for assertion messages)."""
    lines = [
        f"{stats['failures']} of {stats['inputs']} inputs failed "
        f"(ok {stats['ok']}, refused {stats['refused']}):"
    ]
    for f in stats["failed"]:
        lines.append(f"- {f['how']}\n    {f['problem']}: {f['error']}: {f['message'][:300]}")
    return "\n".join(lines)


def environ_int(name: str, default: int) -> int:
    """An integer from the environment (for CI knobs such as the number of inputs)."""
    v = os.environ.get(name)
    return default if v is None or not v.strip() else int(v)


def assert_clean(target: Target, n: int, seed: int = 0, **kw: Any) -> dict:
    """Run ``n`` inputs (``GSHOI_FUZZ_INPUTS`` overrides ``n``) and raise AssertionError listing the
    failures, if any; also require both outcomes to occur (a fuzzer that only ever produces
    refusals, or only valid files, tests little). Returns the counts."""
    stats = run_target(target, environ_int("GSHOI_FUZZ_INPUTS", n), seed, **kw)
    if stats["failures"]:
        raise AssertionError(f"{target.name}: {summarize(stats)}")
    if not (stats["ok"] and stats["refused"]):
        raise AssertionError(f"{target.name}: expected both valid and refused inputs, got {stats}")
    return stats
