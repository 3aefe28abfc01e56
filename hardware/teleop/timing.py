"""Measuring the control loop: per-stage cycle timing, percentiles, and a throttled status line.

:class:`StageTimes` keeps the last ``window`` durations of each named stage (a ring buffer,
so a long run costs fixed memory) and reports p50/p99/max in milliseconds. :class:`StatusLine`
prints a one-line summary to stderr from its own thread every ``interval`` s: the control
thread never writes to a terminal or a pipe (which can block) and never formats text.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

import numpy as np

log = logging.getLogger(__name__)


class Ring:
    """The last ``size`` float samples (a fixed numpy buffer; appends are O(1))."""

    def __init__(self, size: int = 20_000) -> None:
        self._buf = np.empty(int(size))
        self._n = 0

    def add(self, value: float) -> None:
        self._buf[self._n % len(self._buf)] = value
        self._n += 1

    def clear(self) -> None:
        """Forget every sample (a benchmark measuring the steady state only)."""
        self._n = 0

    @property
    def count(self) -> int:
        return self._n

    def values(self) -> np.ndarray:
        return self._buf[: min(self._n, len(self._buf))].copy()

    def percentiles(self, qs: tuple[float, ...] = (50.0, 99.0)) -> list[float | None]:
        v = self.values()
        v = v[np.isfinite(v)]
        if not len(v):
            return [None] * len(qs)
        return [float(x) for x in np.percentile(v, qs)]

    def percentiles_ms(self, qs: tuple[float, ...] = (50.0, 99.0)) -> list[float | None]:
        """:meth:`percentiles` of samples in seconds, in milliseconds rounded to 1 µs."""
        return [None if x is None else round(x * 1e3, 3) for x in self.percentiles(qs)]


class StageTimes:
    """Durations per stage (seconds in, milliseconds out)."""

    def __init__(self, stages: tuple[str, ...], window: int = 20_000) -> None:
        self.stages = stages
        self._rings = {s: Ring(window) for s in stages}

    def add(self, stage: str, seconds: float) -> None:
        self._rings[stage].add(seconds)

    def clear(self) -> None:
        for r in self._rings.values():
            r.clear()

    def summary(self) -> dict[str, dict[str, float | int | None]]:
        out = {}
        for s, r in self._rings.items():
            p50, p99 = r.percentiles()
            v = r.values()
            out[s] = {
                "p50_ms": None if p50 is None else round(p50 * 1e3, 4),
                "p99_ms": None if p99 is None else round(p99 * 1e3, 4),
                "max_ms": round(float(v.max()) * 1e3, 4) if len(v) else None,
                "count": r.count,
            }
        return out


class StatusLine:
    """A thread that writes ``text()`` to ``stream`` every ``interval`` s: on a terminal it
    rewrites one line (carriage return); elsewhere (a log file, a pipe) it writes a line every
    ``max(interval, 1)`` s. :meth:`stop` ends the line."""

    def __init__(self, text: Callable[[], str], interval: float = 0.5, stream: TextIO | None = None) -> None:
        self._text = text
        self._stream = stream if stream is not None else sys.stderr
        try:
            self._tty = bool(self._stream.isatty())
        except (AttributeError, ValueError):
            self._tty = False
        self.interval = float(interval) if self._tty else max(float(interval), 1.0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lines = 0

    def start(self) -> StatusLine:
        self._thread = threading.Thread(target=self._run, name="teleop-status", daemon=True)
        self._thread.start()
        return self

    def _write(self, final: bool = False) -> None:
        try:
            line = self._text()
            if self._tty:
                self._stream.write("\r\x1b[2K" + line + ("\n" if final else ""))
            else:
                self._stream.write(line + "\n")
            self._stream.flush()
            self.lines += 1
        except Exception:  # a closed stderr must never stop the loop
            pass

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self._write()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            self._write(final=True)
            self._thread = None


def set_rt_priority(priority: int) -> int:
    """Move the calling thread to the real-time scheduler (Linux ``SCHED_FIFO``) at ``priority``
    (teleop config ``rt_priority``); returns the priority in effect (0: the normal scheduler,
    also when the system refuses: no ``SCHED_FIFO`` or no right to it, which is logged)."""
    if priority <= 0:
        return 0
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: the calling thread
    except (AttributeError, OSError) as exc:
        log.warning(
            "teleop: cannot run the control thread at real-time priority %d (%s); it runs on the "
            "normal scheduler (rt_priority in docs/teleop.md)",
            priority,
            exc,
        )
        return 0
    return int(priority)


def now() -> float:
    """The loop's clock (the trackers' frame timestamps use the same one)."""
    return time.monotonic()
