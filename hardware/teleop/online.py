"""``--denoise online``: the online denoiser in a worker that the control thread never waits for.

Each accepted frame's keypoints go to :meth:`OnlineStage.submit`, which returns at once; a
worker thread runs the :data:`~hardware.teleop.denoise.OnlineFn` (the online denoiser,
:func:`~hardware.teleop.denoise.make_online_fn`) on the newest frame it has been given. Frames
that arrive while it is busy replace the waiting one (``superseded``), so a slow denoiser lowers
its own rate, never the loop's.

The control loop sends a new frame at once, undenoised, and sends its denoised version on the
first tick after :meth:`result` has it (usually one or two ticks later). A result is the
correction d − k of its frame (denoised minus input). One that comes after a newer frame has
arrived is applied to that frame only while the two frames are at most ``max_carry_s`` apart
(``carried``; default 20 ms, so a 110 fps Leap, whose frames come faster than the denoiser,
still gets denoised frames), else dropped (``late``). A correction carried further was measured
and rejected: on the shipped ``anchor`` checkpoint's validation tracks (tracker noise, 30 fps) a
correction one frame (33 ms) old left the MPJPE where the input was (8.98 against 9.02 mm, the
frame's own correction 8.58) and doubled the jitter: the corrections undo per-frame noise,
which does not carry over. Whether a 10–20 ms carry helps at 110 fps is not measured (the
benchmark's tracks are 30 fps); ``bench/teleop.py`` counts how often it happens.

The stats give the worker's latency (submit → result) and, in live mode, the *added latency*:
from the frame's undenoised servo write to its denoised one. In stepped (replay) mode the stage
runs inline (``synchronous=True``): each frame is sent denoised on its own tick, so a replay is
deterministic. A failing denoiser (any exception, or a non-finite or misshaped result) is
counted (``failures``) and logged once; its frame stays undenoised.
"""

from __future__ import annotations

import copy
import logging
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from .denoise import OnlineFn
from .timing import Ring

log = logging.getLogger(__name__)

__all__ = ["OnlineChain", "OnlineStage"]


class OnlineStage:
    """The online mode's worker (module docstring).

    Args:
        fn: keypoints [21, 3] (tracker frame), frame time (s) → denoised keypoints [21, 3].
            An optional ``fn.reset()`` is called (on the worker) after :meth:`reset`.
        synchronous: run ``fn`` inline in :meth:`submit` (stepped mode).
        max_carry_s: the largest frame-time gap over which a correction is carried (module
            docstring); 0 never carries.
    """

    def __init__(self, fn: OnlineFn, *, synchronous: bool = False, max_carry_s: float = 0.02) -> None:
        if not max_carry_s >= 0:
            raise ValueError(f"max_carry_s must be ≥ 0, got {max_carry_s}")
        self.fn = fn
        self.synchronous = synchronous
        self.max_carry_s = float(max_carry_s)
        self._lock = threading.Lock()
        self._job: tuple[int, int, np.ndarray, float, float] | None = None  # epoch, key, kp, t, submitted
        self._result: tuple[int, int, float, np.ndarray] | None = None  # epoch, key, t, correction
        self._newest: tuple[int, float] | None = None  # the newest frame submitted: key, t
        self._epoch = 0
        self._reset_fn = False
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.latency = Ring(4096)  # submit → result (s)
        self.compute = Ring(4096)  # fn's own time (s)
        self.added = Ring(4096)  # the frame's undenoised servo write → its denoised one (s, live)
        self.counts = {"submitted": 0, "results": 0, "applied": 0, "superseded": 0, "carried": 0, "late": 0,
                       "failures": 0}  # fmt: skip
        self.last_error: str | None = None
        self._t_results: deque[float] = deque(maxlen=1000)  # when the last results came (rate)
        self._thread: threading.Thread | None = None
        if not synchronous:
            self._thread = threading.Thread(target=self._worker, name="teleop-online", daemon=True)
            self._thread.start()

    # -- control thread ------------------------------------------------------------------------
    def submit(self, keypoints: np.ndarray, t: float, key: int) -> None:
        """Hand over the frame ``key`` (its sequence number) at time ``t``; never waits
        (synchronous: denoises it before returning)."""
        kp = np.array(keypoints, dtype=np.float64)
        self.counts["submitted"] += 1
        with self._lock:
            self._newest = (key, float(t))
            if self.synchronous:
                job = (self._epoch, key, kp, float(t), time.perf_counter())
            else:
                if self._job is not None:
                    self.counts["superseded"] += 1
                self._job = (self._epoch, key, kp, float(t), time.perf_counter())
        if self.synchronous:
            if self._reset_fn:
                self._call_reset()
            self._run_job(*job)
        else:
            self._wake.set()

    def result(self, key: int) -> tuple[np.ndarray, bool] | None:
        """(correction [21, 3], carried) for frame ``key``, once, when there is one: the denoised
        minus the input keypoints of ``key`` itself (carried False) or of an older frame at most
        ``max_carry_s`` before it (carried True); else None."""
        with self._lock:
            res, newest = self._result, self._newest
            if res is None or res[0] != self._epoch or newest is None or newest[0] != key:
                return None
            if res[1] != key and newest[1] - res[2] > self.max_carry_s:
                self._result = None
                self.counts["late"] += 1
                return None
            self._result = None
            carried = res[1] != key
            self.counts["carried" if carried else "applied"] += 1
        return res[3], carried

    def reset(self) -> None:
        """Forget the past (tracking re-engaged): drop the waiting frame and any result, and reset
        the denoiser's history before its next frame."""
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
            log.warning("online denoiser failed (frames stay undenoised; counted): %s", exc)
        self.last_error = f"{type(exc).__name__}: {exc}"

    def _run_job(self, epoch: int, key: int, kp: np.ndarray, t: float, submitted: float) -> None:
        a = time.perf_counter()
        try:
            out = np.asarray(self.fn(kp, t), dtype=np.float64)
            if out.shape != kp.shape or not np.isfinite(out).all():
                raise ValueError(f"the denoiser returned a non-finite or {out.shape} result for [21, 3]")
        except Exception as exc:
            self._fail(exc)
            return
        done = time.perf_counter()
        with self._lock:
            if epoch != self._epoch:  # reset while computing: the result belongs to the old past
                return
            self.counts["results"] += 1
            self._result = (epoch, key, t, out - kp)
        self.compute.add(done - a)
        self.latency.add(done - submitted)
        self._t_results.append(done)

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
        add50, add99 = self.added.percentiles_ms()
        ts = self._t_results
        span = ts[-1] - ts[0] if len(ts) > 1 else 0.0
        return {
            **self.counts,
            "synchronous": self.synchronous,
            "rate_hz": round((len(ts) - 1) / span, 2) if span > 0 else None,
            "latency_p50_ms": lat50,
            "latency_p99_ms": lat99,
            "compute_p50_ms": c50,
            "compute_p99_ms": c99,
            "added_latency_p50_ms": add50,
            "added_latency_p99_ms": add99,
            "last_error": self.last_error,
        }


class OnlineChain:
    """The control loop's side of the online mode: the worker (:class:`OnlineStage`), and an IK
    and filter of its own for the denoised frames (warm starts and filter state that see only
    denoised frames), plus the bookkeeping of the frame that waits for its result.

    Args:
        fn: the online denoiser (:data:`~hardware.teleop.denoise.OnlineFn`).
        ik: the loop's :class:`~gshoi.hand.stream_ik.StreamingIK` (cloned, not shared).
        filt: the loop's filter or None (copied, not shared).
        times: the loop's :class:`~hardware.teleop.timing.StageTimes` (stages ``online``, ``ik``).
        synchronous: stepped mode (the stage runs inline).
    """

    def __init__(self, fn: OnlineFn, ik, filt, times, *, synchronous: bool) -> None:
        self.stage = OnlineStage(fn, synchronous=synchronous)
        self.ik = ik.clone()
        self.filter = copy.deepcopy(filt)
        self.times = times
        self.waiting: int | None = None  # the frame sent undenoised whose result is due
        self._sent: float | None = None  # when that frame's undenoised write returned
        self.ik_failed = 0

    def warmup(self) -> None:
        self.ik.warmup()

    def new_frame(self, frame, keypoints: np.ndarray) -> np.ndarray:
        """A new accepted frame (its IK keypoints given): hand it to the worker; returns the
        keypoints to send now (denoised at once in stepped mode, else these)."""
        self.waiting = None
        a = time.perf_counter()
        self.stage.submit(frame.keypoints, frame.timestamp, frame.seq)
        res = self.stage.result(frame.seq)
        self.times.add("online", time.perf_counter() - a)
        if not self.stage.synchronous and (res is None or res[1]):
            self.waiting = frame.seq  # sent as it is now, and again when its own result is there
        if res is not None:
            return self._solve(frame.keypoints + res[0], frame, keypoints)
        return keypoints

    def poll(self, frame) -> np.ndarray | None:
        """On a tick without a new frame: the waiting frame's denoised keypoints when a result
        for it is there (a carried one first, then its own), else None."""
        if self.waiting is None or frame is None or frame.seq != self.waiting:
            return None
        a = time.perf_counter()
        res = self.stage.result(frame.seq)
        self.times.add("online", time.perf_counter() - a)
        if res is None:
            return None
        if not res[1]:
            self.waiting = None  # its own result: nothing more to wait for
        return self._solve(frame.keypoints + res[0], frame, None)

    def sent(self, done: float, *, new: bool, denoised: bool, live: bool) -> None:
        """After the servo write (``done``, perf_counter): time the added latency of denoised
        sends (live mode)."""
        if new and self.waiting is not None:
            self._sent = done
        elif denoised and live and self._sent is not None:
            self.stage.added.add(done - self._sent)

    def _solve(self, clean: np.ndarray, frame, fallback):
        a = time.perf_counter()
        res = self.ik.step(clean, frame.confidence_array())
        self.times.add("ik", time.perf_counter() - a)
        if not res.solved:
            self.ik_failed += 1
            return fallback
        return res.keypoints if self.filter is None else self.filter(res.keypoints, frame.timestamp)

    def reset(self) -> None:
        """Tracking re-engaged: reset the denoiser's past, the IK's warm start and the filter."""
        self.stage.reset()
        self.ik.reset()
        if self.filter is not None:
            self.filter.reset()
        self.waiting = None

    def close(self) -> None:
        self.stage.close()

    def clear_measures(self) -> None:
        """Forget the timing samples (not the counts)."""
        st = self.stage
        for ring in (st.latency, st.compute, st.added):
            ring.clear()
        st._t_results.clear()

    def stats(self) -> dict[str, Any]:
        return {**self.stage.stats(), "ik_failed": self.ik_failed}
