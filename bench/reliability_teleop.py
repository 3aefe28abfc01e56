"""Crash safety of teleop recordings: ``gshoi teleop --record`` is killed (SIGKILL) at random,
seeded moments and every recording must still read, losing at most 0.1 s. Prints one JSON object.

    python bench/reliability_teleop.py [--quick] [--seed 0] [--runs N]

Each run starts ``gshoi teleop --tracker synthetic:SEED --servo none|sim --record PATH`` in its own
process group (servo ``none`` and ``sim`` alternate), waits until the recording holds its first
ticks, sleeps a seeded random 0.2-3 s and kills the group with SIGKILL. The recording is then read
with :func:`hardware.teleop.record.read_recording`. ``lost_s`` is the time from the kill to the
last tick the file kept (both on CLOCK_MONOTONIC, which the recorder stamps ticks with). A run is a
failure if the file does not read or loses more than ``MAX_LOST_S``.

Report: ``runs``, ``readable``, ``failures`` (must be 0), ``lost_s_max`` / ``lost_s_mean``,
``frames_lost`` (ticks the control loop ran after the last one kept, at its measured rate, summed),
``torn_tail_bytes_max`` (bytes of a half-written last record the reader dropped).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MAX_LOST_S = 0.1
FULL_RUNS, QUICK_RUNS = 20, 3


def _has_ticks(path: Path) -> bool:
    from hardware.teleop.record import read_recording

    if not path.exists() or path.stat().st_size == 0:
        return False
    try:
        return read_recording(path).num_ticks > 0
    except Exception:  # the header is still being written
        return False


def kill_run(path: Path, servo: str, delay_s: float, seed: int, timeout: float = 120.0) -> dict:
    """One recording killed ``delay_s`` after its first ticks: what the file kept."""
    from hardware.emulators.faults import child_env
    from hardware.teleop.record import read_recording

    argv = [sys.executable, "-m", "gshoi.cli", "teleop", "--tracker", f"synthetic:{seed}", "--servo", servo,
            "--record", str(path), "--quiet", "--no-stdin"]  # fmt: skip
    p = subprocess.Popen(argv, env=child_env(), cwd=str(REPO), stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    try:
        end = time.monotonic() + timeout
        while not _has_ticks(path):
            if p.poll() is not None or time.monotonic() > end:
                err = p.stderr.read().decode(errors="replace")[-500:] if p.poll() is not None else "timeout"
                return {"servo": servo, "readable": False, "error": f"no ticks before the kill: {err}"}
            time.sleep(0.02)
        time.sleep(delay_s)
        t_kill = time.monotonic()
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)
    out = {"servo": servo, "delay_s": round(delay_s, 3)}
    try:
        rec = read_recording(path)
    except Exception as exc:  # a recording that does not read is exactly the failure looked for
        return out | {"readable": False, "error": f"{type(exc).__name__}: {exc}"[:500]}
    t = rec.ticks["t"]
    lost = float(t_kill - t[-1])
    rate = (len(t) - 1) / float(t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
    return out | {
        "readable": True,
        "ticks": int(rec.num_ticks),
        "lost_s": round(lost, 4),
        "frames_lost": round(max(lost, 0.0) * rate),
        "torn_tail_bytes": int(rec.dropped_bytes),
    }


def run(full: bool = True, seed: int = 0, runs: int | None = None) -> dict:
    """``runs`` kills (20 full, 3 quick) at seeded random moments; counts and the worst loss."""
    n = runs or (FULL_RUNS if full else QUICK_RUNS)
    rng = random.Random(seed)
    t0 = time.perf_counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="gshoi-teleop-crash-") as tmp:
        for r in range(n):
            servo = ("none", "sim")[r % 2]
            res = kill_run(Path(tmp) / f"run{r}.gstl", servo, rng.uniform(0.2, 3.0), seed + r)
            res["run"] = r
            results.append(res)
            print(json.dumps(res), file=sys.stderr, flush=True)
    readable = [x for x in results if x["readable"]]
    failed = [x for x in results if not x["readable"] or x["lost_s"] > MAX_LOST_S]
    lost = [x["lost_s"] for x in readable]
    return {
        "bench": "reliability_teleop",
        "full": full,
        "seed": seed,
        "runs": n,
        "readable": len(readable),
        "failures": len(failed),
        "failed_runs": failed,
        "max_lost_allowed_s": MAX_LOST_S,
        "lost_s_max": max(lost) if lost else None,
        "lost_s_mean": round(sum(lost) / len(lost), 4) if lost else None,
        "frames_lost": sum(x["frames_lost"] for x in readable),
        "torn_tail_bytes_max": max((x["torn_tail_bytes"] for x in readable), default=0),
        "seconds": round(time.perf_counter() - t0, 1),
    }


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))  # bench/hardware.py must not shadow the hardware package
    from gshoi.versions import with_versions

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_RUNS} runs instead of {FULL_RUNS}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--runs", type=int, default=None)
    a = ap.parse_args()
    print(json.dumps(with_versions(run(full=not a.quick, seed=a.seed, runs=a.runs)), indent=1))
