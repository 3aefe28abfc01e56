"""``--denoise online``: the causal denoiser in a worker that the control thread never waits for.

The control thread hands every accepted frame's keypoints to :meth:`OnlineStage.__call__`,
which returns at once. A worker thread runs the :data:`~hardware.teleop.denoise.OnlineFn`
(the causal denoiser, :func:`~hardware.teleop.denoise.make_online_fn`) on the newest frame
it has been given; frames that arrive while it is busy are superseded (counted as
``superseded``), so a slow denoiser lowers its own rate, never the loop's.

What the control thread applies is the newest result's *correction*: for a result computed on
the frame at time t_r, with input k_r and output d_r, the live frame k_t leaves as
k_t + (d_r − k_r). The correction (a joint offset that changes slowly: a bias, a contact) is
carried onto the present frame instead of sending the old frame itself, so denoising adds no
motion delay; what it adds is the correction's age, t − t_r, which the stats report
(``age_p50/p99_ms``) beside the worker's own latency (submit → result, ``latency_p50/p99_ms``).
A result older than ``max_age_s`` is not applied (``stale``: the frame goes on undenoised), nor
is one from before a :meth:`reset` (the watchdog's re-engagement resets the denoiser's past).

In stepped (replay) mode the stage runs inline (``synchronous=True``): each frame gets its own
result, so a replay is deterministic. A failing denoiser (any exception) is counted
(``failures``) and logged once; its frame goes on undenoised.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from .denoise import OnlineFn
from .timing import Ring

log = logging.getLogger(__name__)

__all__ = ["OnlineStage"]


class OnlineStage:
    """The online mode's worker and correction transfer (module docstring).

    Args:
        fn: keypoints [21, 3] (tracker frame), frame time (s) → denoised keypoints [21, 3].
            An optional ``fn.reset()`` is called by :meth:`reset`.
        synchronous: run ``fn`` inline (stepped mode).
        max_age_s: a correction older than this (frame time to frame time) is not applied.
    """

    def __init__(self, fn: OnlineFn, *, synchronous: bool = False, max_age_s: float = 0.25) -> None:
        if not max_age_s > 0:
            raise ValueError(f"max_age_s must be positive, got {max_age_s}")
        self.fn = fn
        self.synchronous = synchronous
        self.max_age_s = float(max_age_s)
        self._lock = threading.Lock()
        self._job: tuple[int, np.ndarray, float, float] | None = None  # epoch, kp, t, submitted at
        self._result: tuple[int, float, np.ndarray] | None = None  # epoch, frame time, correction
        self._epoch = 0
        self._reset_fn = False
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.latency = Ring(4096)  # submit → result (s)
        self.compute = Ring(4096)  # fn's own time (s)
        self.age = Ring(4096)  # the applied correction's age (s)
        self.counts = {"submitted": 0, "results": 0, "superseded": 0, "applied": 0, "stale": 0,
                       "failures": 0}  # fmt: skip
        self.last_error: str | None = None
        self._t_first_result: float | None = None
        self._t_last_result: float | None = None
        self._thread: threading.Thread | None = None
        if not synchronous:
            self._thread = threading.Thread(target=self._worker, name="teleop-online", daemon=True)
            self._thread.start()

    # -- control thread ------------------------------------------------------------------------
    def __call__(self, keypoints: np.ndarray, t: float) -> np.ndarray:
        """Submit the frame and return it with the newest applicable correction (never waits)."""
        kp = np.asarray(keypoints, dtype=np.float64)
        self.counts["submitted"] += 1
        if self.synchronous:
            if self._reset_fn:
                self._call_reset()
            self._run_job(self._epoch, kp, float(t), time.perf_counter())
        else:
            with self._lock:
                if self._job is not None:
                    self.counts["superseded"] += 1
                self._job = (self._epoch, kp.copy(), float(t), time.perf_counter())
            self._wake.set()
        with self._lock:
            res = self._result
        if res is None or res[0] != self._epoch:
            return kp
        age = float(t) - res[1]
        if age > self.max_age_s:
            self.counts["stale"] += 1
            return kp
        self.counts["applied"] += 1
        self.age.add(max(age, 0.0))
        return kp + res[2]

    def reset(self) -> None:
        """Forget the past (tracking re-engaged): drop the pending job and the current correction,
        and reset the denoiser's history before its next frame."""
        with self._lock:
            self._epoch += 1
            self._job = None
            self._result = None
            self._reset_fn = True

    # -- worker --------------------------------------------------------------------------------
    def _call_reset(self) -> None:
        self._reset_fn = False
        reset = getattr(self.fn, "reset", None)
        if reset is not None:
            try:
                reset()
            except Exception as exc:  # a failing reset must not stop the worker
                self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        self.counts["failures"] += 1
        if self.last_error is None:
            log.warning("online denoiser failed (frames go on undenoised; counted): %s", exc)
        self.last_error = f"{type(exc).__name__}: {exc}"

    def _run_job(self, epoch: int, kp: np.ndarray, t: float, submitted: float) -> None:
        a = time.perf_counter()
        try:
            out = np.asarray(self.fn(kp, t), dtype=np.float64)
            if out.shape != kp.shape or not np.isfinite(out).all():
                raise ValueError(f"the denoiser returned {out.shape} with non-finite values or a wrong shape")
        except Exception as exc:
            self._fail(exc)
            return
        done = time.perf_counter()
        with self._lock:
            if epoch != self._epoch:  # reset while computing: the result belongs to the old past
                return
            self._result = (epoch, t, out - kp)
            self.counts["results"] += 1
        self.compute.add(done - a)
        self.latency.add(done - submitted)
        self._t_first_result = done if self._t_first_result is None else self._t_first_result
        self._t_last_result = done

    def _worker(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            with self._lock:
                job, self._job = self._job, None
                reset = self._reset_fn
            if reset:
                self._call_reset()
            if job is not None and not self._stop.is_set():
                self._run_job(*job)

    def close(self, timeout: float = 2.0) -> None:
        """Stop the worker (its current frame finishes first)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning("the online denoiser's worker did not stop within %.1f s", timeout)

    def stats(self) -> dict[str, Any]:
        lat50, lat99 = self.latency.percentiles_ms()
        c50, c99 = self.compute.percentiles_ms()
        age50, age99 = self.age.percentiles_ms()
        n = self.counts["results"]
        span = (self._t_last_result or 0.0) - (self._t_first_result or 0.0)
        return {
            **self.counts,
            "synchronous": self.synchronous,
            "rate_hz": round((n - 1) / span, 2) if n > 1 and span > 0 else None,
            "latency_p50_ms": lat50,
            "latency_p99_ms": lat99,
            "compute_p50_ms": c50,
            "compute_p99_ms": c99,
            "age_p50_ms": age50,
            "age_p99_ms": age99,
            "max_age_s": self.max_age_s,
            "last_error": self.last_error,
        }
