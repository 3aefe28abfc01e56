"""The tracker interface: one context manager per hand-tracking source.

A :class:`Tracker` connects to its source, runs a background reader thread and keeps the
latest :class:`HandFrame` of each hand side. Every frame handed out has 21 finite keypoints
in metres in gshoi's frame (MediaPipe order, see :mod:`gshoi.hand.topology`); anything the
reader could not turn into such a frame (malformed message, out-of-range value, NaN/Inf, a
frame without a hand) is skipped and counted in :meth:`Tracker.stats`: every message lands in
exactly one counter, and an unexpected exception while handling one message is counted in
``errors`` without stopping the reader (:meth:`Tracker._handle`).

While the device is gone (or the hand is not seen) :meth:`Tracker.status` says so and hands
back the last good frame, so a consumer can hold the last pose: ``state`` is "tracking",
"stale" (connected, but no fresh frame), "lost" (connection down, reconnecting) or "waiting"
(no frame yet). Outages are timed: ``last_outage_s``/``max_outage_s`` in :meth:`Tracker.stats`
run from the moment the connection was lost to the first frame after it came back.

Spec strings select a tracker: :func:`hardware.trackers.factory.open_tracker`. A device that
cannot be opened raises :class:`hardware.errors.DeviceError` from :meth:`Tracker.connect`.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gshoi.errors import GshoiError
from gshoi.hand.topology import NUM_KEYPOINTS

log = logging.getLogger(__name__)

SIDES = ("right", "left")
#: Counters every tracker reports (subclasses may add more).
COUNTERS = (
    "messages",  # raw messages / lines / reports received
    "frames",  # hand frames published
    "malformed",  # messages that could not be parsed (bad JSON, truncated line, missing field)
    "out_of_range",  # messages with a value outside the device's range
    "nonfinite",  # frames rejected for NaN/Inf keypoints or confidence
    "dropped",  # frames the device produced that never reached us (id gaps, noise-model drops)
    "no_hand",  # messages without a usable hand
    "stale",  # latest() calls that found only a frame older than max_age
    "gaps",  # gaps between consecutive frames longer than stale_after
    "overflow",  # frames pushed out of the drain() history before anyone read them
    "reconnects",  # successful reconnections after a lost connection
    "disconnects",  # connections lost or failed attempts
    "errors",  # unexpected exceptions caught in the reader
)
#: Counters a message can end in (each message counts in exactly one of these, or in a
#: source-specific one such as Leap's ``handshakes``/``events``); ``frames`` for one-hand sources.
OUTCOMES = ("frames", "malformed", "out_of_range", "nonfinite", "no_hand", "errors")
#: :attr:`TrackingStatus.state` values.
STATES = ("tracking", "stale", "lost", "waiting")


@dataclass
class HandFrame:
    """One tracked hand at one instant."""

    timestamp: float  # host time.monotonic() at receipt (s)
    keypoints: np.ndarray  # [21, 3] metres, gshoi frame, MediaPipe order
    confidence: np.ndarray | float  # [21] per keypoint or one per hand, in [0, 1]
    side: str  # "right" or "left"
    source: str  # tracker kind, e.g. "leap-ws"
    seq: int = 0  # publish counter of the tracker (1, 2, ...)
    device_time: float | None = None  # the device's own timestamp (s), if it sends one
    data: dict[str, Any] = field(default_factory=dict)  # source extras (glove curls, ground truth, ...)

    def confidence_array(self) -> np.ndarray:
        """[21] per-keypoint confidence (a per-hand value is broadcast)."""
        return np.broadcast_to(np.asarray(self.confidence, dtype=np.float64), (NUM_KEYPOINTS,)).copy()


@dataclass(frozen=True)
class TrackingStatus:
    """What a consumer should do now: use ``frame`` (``state == "tracking"``) or hold the last pose.

    ``frame`` is the newest frame of the side whether fresh or not (None before the first one);
    ``state`` is "tracking" (fresh), "stale" (connected but the newest frame is older than
    ``max_age``: hand not seen, device paused), "lost" (the connection is down; the reader is
    reconnecting) or "waiting" (connected, no frame yet). ``age_s`` is the frame's age.
    """

    state: str
    frame: HandFrame | None
    age_s: float | None
    connected: bool

    @property
    def hold(self) -> bool:
        """True when the consumer should keep its last command instead of following ``frame``."""
        return self.state != "tracking"


class Tracker:
    """Base class: lifecycle, the reader thread, latest frames and live statistics.

    Subclasses implement :meth:`_run` (the reader loop, which returns when
    ``self._stop`` is set) and optionally :meth:`_open` (synchronous setup in
    :meth:`connect`, so that a wrong port fails at once with a clear error),
    :meth:`_interrupt` (wake a blocked reader on close) and :meth:`_close_device`.

    Args:
        side: preferred hand for :meth:`latest`: "right", "left" or "any" (newest).
        stale_after: a frame older than this (s) is stale for :meth:`latest`.
        history: how many frames :meth:`drain` can buffer.
    """

    source = "tracker"

    def __init__(self, *, side: str = "right", stale_after: float = 0.25, history: int = 8192) -> None:
        if side not in (*SIDES, "any"):
            raise GshoiError(f"tracker side must be 'right', 'left' or 'any', got {side!r}")
        if not stale_after > 0:
            raise GshoiError(f"tracker stale_after must be positive seconds, got {stale_after}")
        self.side = side
        self.stale_after = float(stale_after)
        self.spec = self.source
        self._cond = threading.Condition()
        self._latest: dict[str, HandFrame] = {}
        self._history: deque[HandFrame] = deque(maxlen=int(history))
        self._times: deque[float] = deque(maxlen=1024)
        self._counts = dict.fromkeys(COUNTERS, 0)
        self._by_side = dict.fromkeys(SIDES, 0)
        self._seq = 0
        self._first_time: float | None = None
        self._last_time: float | None = None
        self._started: float | None = None
        self._connected = False
        self._last_error: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lost_at: float | None = None  # when the connection went down (None: up or never up)
        self._was_connected = False
        self._outages: dict[str, Any] = {"outages": 0, "last_outage_s": None, "max_outage_s": None}
        self._error_logged = 0

    # -- lifecycle -----------------------------------------------------------------------
    def connect(self) -> Tracker:
        """Open the source and start the reader thread (idempotent)."""
        if self._thread is not None and self._thread.is_alive():
            return self
        self._stop.clear()
        self._open()
        self._started = time.monotonic()
        self._thread = threading.Thread(target=self._run_guarded, name=f"{self.source}-reader", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 5.0) -> None:
        """Stop the reader and release the device."""
        self._stop.set()
        try:
            self._interrupt()
        except Exception:  # waking the reader is best effort
            log.debug("%s: interrupt failed", self.source, exc_info=True)
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                log.warning("%s reader did not stop within %.1f s", self.source, timeout)
        try:
            self._close_device()
        finally:
            self._set_connected(False)

    def __enter__(self) -> Tracker:
        return self.connect()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # -- subclass hooks ------------------------------------------------------------------
    def _open(self) -> None:
        """Synchronous setup before the reader starts (raise DeviceError if the device won't open)."""

    def _run(self) -> None:
        raise NotImplementedError

    def _interrupt(self) -> None:
        """Wake a reader blocked on I/O after ``_stop`` was set."""

    def _close_device(self) -> None:
        """Release the device after the reader stopped."""

    def _extra_stats(self) -> dict[str, Any]:
        return {}

    def _run_guarded(self) -> None:
        try:
            self._run()
        except Exception as exc:  # the reader must never die silently
            log.exception("%s reader crashed", self.source)
            self._count("errors")
            self._last_error = repr(exc)
        finally:
            self._set_connected(False)

    def _handle(self, handler, message) -> None:
        """Run ``handler(message)`` for one message; an unexpected exception is counted in
        ``errors`` (and logged, the first few times with a traceback) instead of ending the reader."""
        try:
            handler(message)
        except Exception as exc:
            self._count("errors")
            self._error(exc)
            self._error_logged += 1
            if self._error_logged <= 3:
                log.exception(
                    "%s: error while handling %s (the reader keeps running)", self.source, repr(message)[:80]
                )

    # -- publishing (reader side) ----------------------------------------------------------
    def _count(self, key: str, n: int = 1) -> None:
        with self._cond:
            self._counts[key] = self._counts.get(key, 0) + n

    def _set_connected(self, flag: bool) -> None:
        with self._cond:
            if self._connected and not flag and not self._stop.is_set():
                self._lost_at = time.monotonic()  # the outage runs until the next frame
            if flag:
                self._was_connected = True
            self._connected = flag
            self._cond.notify_all()

    def _error(self, exc: BaseException | str) -> None:
        with self._cond:
            self._last_error = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"

    def _publish(
        self,
        keypoints: np.ndarray,
        confidence: np.ndarray | float = 1.0,
        side: str = "right",
        *,
        device_time: float | None = None,
        data: dict[str, Any] | None = None,
        timestamp: float | None = None,
    ) -> HandFrame | None:
        """Validate and publish one hand. keypoints: [21, 3] m. Returns None if rejected."""
        kp = np.asarray(keypoints, dtype=np.float64)
        conf = np.asarray(confidence, dtype=np.float64)
        if kp.shape != (NUM_KEYPOINTS, 3) or conf.shape not in ((), (NUM_KEYPOINTS,)) or side not in SIDES:
            self._count("malformed")
            return None
        if not (np.isfinite(kp).all() and np.isfinite(conf).all()):
            self._count("nonfinite")
            return None
        conf = np.clip(conf, 0.0, 1.0)
        now = time.monotonic() if timestamp is None else float(timestamp)
        with self._cond:
            self._seq += 1
            frame = HandFrame(
                timestamp=now,
                keypoints=kp,
                confidence=float(conf) if conf.ndim == 0 else conf,
                side=side,
                source=self.source,
                seq=self._seq,
                device_time=device_time,
                data=data or {},
            )
            if self._last_time is not None and now - self._last_time > self.stale_after:
                self._counts["gaps"] += 1
            if self._lost_at is not None:
                outage = round(now - self._lost_at, 4)
                self._lost_at = None
                o = self._outages
                o["outages"] += 1
                o["last_outage_s"] = outage
                o["max_outage_s"] = outage if o["max_outage_s"] is None else max(o["max_outage_s"], outage)
            if self._first_time is None:
                self._first_time = now
            self._last_time = now
            self._latest[side] = frame
            if len(self._history) == self._history.maxlen:
                self._counts["overflow"] += 1
            self._history.append(frame)
            if self.side in ("any", side):
                self._times.append(now)
            self._by_side[side] += 1
            self._counts["frames"] += 1
            self._cond.notify_all()
        return frame

    # -- consumer API ----------------------------------------------------------------------
    def _pick(self, side: str | None) -> HandFrame | None:
        side = self.side if side is None else side
        if side == "any":
            frames = list(self._latest.values())
            return max(frames, key=lambda f: f.seq) if frames else None
        return self._latest.get(side)

    def latest(self, side: str | None = None, max_age: float | None = None) -> HandFrame | None:
        """The newest frame of ``side`` (default: the tracker's), or None if none is fresh.

        A frame older than ``max_age`` (default ``stale_after``) counts as stale.
        """
        max_age = self.stale_after if max_age is None else max_age
        with self._cond:
            frame = self._pick(side)
            if frame is None:
                return None
            if time.monotonic() - frame.timestamp > max_age:
                self._counts["stale"] += 1
                return None
            return frame

    def status(self, side: str | None = None, max_age: float | None = None) -> TrackingStatus:
        """Track or hold: the newest frame of ``side`` with the tracker's state (see
        :class:`TrackingStatus`). A frame older than ``max_age`` (default ``stale_after``) is
        held, not fresh; like :meth:`latest`, such a call counts as ``stale``."""
        max_age = self.stale_after if max_age is None else max_age
        with self._cond:
            frame = self._pick(side)
            age = None if frame is None else time.monotonic() - frame.timestamp
            if age is not None and age > max_age:
                self._counts["stale"] += 1
            return TrackingStatus(self._state(frame, age, max_age), frame, age, self._connected)

    def _state(self, frame: HandFrame | None, age: float | None, max_age: float) -> str:
        if not self._connected and self._was_connected:
            return "lost"
        if frame is None or age is None:
            return "waiting"
        return "stale" if age > max_age else "tracking"

    def wait_frame(
        self, timeout: float = 1.0, side: str | None = None, newer_than: int | None = None
    ) -> HandFrame | None:
        """Block until a frame with ``seq > newer_than`` arrives (default: newer than the
        current one; ``newer_than=0`` accepts any frame) or ``timeout`` s pass."""
        deadline = time.monotonic() + timeout
        with self._cond:
            current = self._pick(side)
            seq0 = newer_than if newer_than is not None else (current.seq if current is not None else 0)
            while True:
                frame = self._pick(side)
                if frame is not None and frame.seq > seq0:
                    return frame
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)

    def drain(self, side: str | None = None) -> list[HandFrame]:
        """Every frame published since the last drain (oldest first), optionally of one side."""
        with self._cond:
            frames = list(self._history)
            self._history.clear()
        if side is not None and side != "any":
            frames = [f for f in frames if f.side == side]
        return frames

    def status_state(self) -> str:
        """:attr:`TrackingStatus.state` of the preferred side, without counting a stale call."""
        with self._cond:
            frame = self._pick(None)
            age = None if frame is None else time.monotonic() - frame.timestamp
            return self._state(frame, age, self.stale_after)

    def stats(self) -> dict[str, Any]:
        """Live statistics: counters, rates, connection state, last error."""
        now = time.monotonic()
        with self._cond:
            out: dict[str, Any] = {"source": self.source, "spec": self.spec, "connected": self._connected}
            out.update(self._counts)
            times = list(self._times)
            recent = [t for t in times if t >= times[-1] - 1.0] if times else []
            fresh = bool(times) and now - times[-1] < 1.0
            fps = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 and fresh else 0.0
            span = (times[-1] - times[0]) if len(times) > 1 else 0.0
            n_side = self._counts["frames"] if self.side == "any" else self._by_side[self.side]
            out["frames_by_side"] = dict(self._by_side)
            out["fps"] = round(fps, 2)  # frames of the preferred side per second, last second
            out["mean_fps"] = round((min(n_side, len(times)) - 1) / span, 2) if span > 0 else 0.0
            out["uptime_s"] = round(now - self._started, 3) if self._started is not None else 0.0
            out["last_frame_age_s"] = round(now - self._last_time, 3) if self._last_time is not None else None
            out["last_error"] = self._last_error
            out.update(self._outages)
            out["lost_for_s"] = round(now - self._lost_at, 3) if self._lost_at is not None else None
        out["state"] = self.status_state()
        out.update(self._extra_stats())
        return out
