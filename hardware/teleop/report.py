"""What a teleop run reports: the one-line live status and the stats JSON of a :class:`TeleopLoop`.

Kept apart from :mod:`hardware.teleop.loop` so that the loop module holds the control flow only;
they read the loop's counters and never change them (:func:`clear_measures` clears its timing
samples for benchmarks).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

__all__ = ["clear_measures", "loop_stats", "status_text"]


def status_text(loop) -> str:
    """A loop's one-line status: rate, latency, state, drops and holds."""
    n = loop.counts["ticks"]
    span = (time.perf_counter() - loop._wall0) if loop._wall0 else 0.0
    hz = n / span if span > 0 else 0.0
    p50, p99 = loop.latency.percentiles()
    sup = loop.supervisor
    c = sup.counts if sup is not None else {}
    lat = "-" if p50 is None else f"{p50 * 1e3:.1f}/{p99 * 1e3:.1f}"
    den = f" | denoise {loop.denoise.phase}" if loop.denoise is not None else ""
    return (
        f"teleop {hz:5.1f} Hz | latency p50/p99 {lat} ms | {sup.state if sup else '-'} | "
        f"frames {loop.counts['frames']} refused {loop.counts['refused']} | holds {c.get('holds', 0)} "
        f"lost {c.get('tracking_lost', 0)} | overruns {loop.counts['overruns']}{den}"
    )


def loop_stats(loop, brief: bool = False) -> dict[str, Any]:
    """A :class:`~hardware.teleop.loop.TeleopLoop`'s statistics (the ``--stats`` JSON; docs/teleop.md)."""
    n = loop.counts["ticks"]
    if loop.mode == "live":
        span = time.perf_counter() - loop._wall0 if loop._wall0 else 0.0
    else:
        span = (loop._t_last - loop._t_first) if loop._t_first is not None else 0.0
    p50, p99 = loop.latency.percentiles()
    lat = loop.latency.values()
    sup = loop.supervisor.counts if loop.supervisor is not None else {}
    age50, age99 = loop.frame_age.percentiles_ms()
    late50, late99 = loop.wake_late.percentiles_ms()
    out: dict[str, Any] = {
        "mode": loop.mode,
        "rate_hz": loop.cfg.rate_hz,
        "ticks": n,
        "seconds": round(span, 4),
        "loop_hz": round((n - 1) / span, 2) if n > 1 and span > 0 else 0.0,
        "latency_p50_ms": None if p50 is None else round(p50 * 1e3, 3),
        "latency_p99_ms": None if p99 is None else round(p99 * 1e3, 3),
        "latency_max_ms": round(float(np.nanmax(lat)) * 1e3, 3) if len(lat) else None,
        "frame_age_p50_ms": age50,
        "frame_age_p99_ms": age99,
        "wake_late_p50_ms": late50,
        "wake_late_p99_ms": late99,
        "stages": loop.times.summary(),
        "overruns": loop.counts["overruns"],
        "tracking_lost": sup.get("tracking_lost", 0),
        "holds": sup.get("holds", 0),
        "rests": sup.get("rests", 0),
        "reengages": sup.get("reengages", 0),
        "ramps": sup.get("ramps", 0),
        "held_ticks": sup.get("held_ticks", 0),
        "frames": loop.counts["frames"],
        "refused": loop.counts["refused"],
        "refused_by_reason": dict(loop.refused),
        "ticks_by_state": dict(loop.state_ticks),
        "final_state": loop.supervisor.state if loop.supervisor is not None else None,
        "stop_reason": loop.stop_reason,
        "filter": loop.cfg.filter,
        "denoise": loop.cfg.denoise,
        "observer_errors": loop.observer_errors,
        "rt_priority": loop.rt_priority_applied,
    }
    if loop.denoise is not None:
        out["trigger"] = loop.denoise.stats()
    if loop.online is not None:
        out["online"] = loop.online.stats()
    if loop.recorder is not None:
        out["recording"] = {"path": str(loop.recorder.path), **loop.recorder.counts}
    if not brief:
        if loop.tracker is not None:
            try:
                out["tracker"] = loop.tracker.stats()
            except Exception as exc:
                out["tracker"] = {"error": repr(exc)}
        out["servo"] = loop.servo.stats()
        out["torque_enabled_at_end"] = bool(loop.servo.torque_enabled)
    return out


def clear_measures(loop) -> None:
    """Forget a loop's timing samples (stages, latencies, the online worker's); counts stay."""
    for ring in (loop.times, loop.latency, loop.frame_age, loop.wake_late):
        ring.clear()
    if loop.online is not None:
        loop.online.clear_measures()
