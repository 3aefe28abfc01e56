"""Time limits and cancellation for long-running commands (``--max-seconds``, SIGTERM).

A :class:`Deadline` is checked by ``gshoi dataset make`` (between objects) and ``gshoi train``
(between steps); when it has passed, or :meth:`Deadline.cancel` was called (the CLI does so on
SIGTERM), the command saves what it has, leaves a resumable state and raises
:class:`gshoi.errors.Stopped` (exit status 3 in the CLI). The limit is soft: work in flight (one
object build, one training step, the final checkpoint) finishes first.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator

__all__ = ["Deadline", "stop_on_signals"]


class Deadline:
    """A wall-clock limit (``max_seconds`` from now; None: none) that can also be cancelled."""

    def __init__(self, max_seconds: float | None = None) -> None:
        if max_seconds is not None and not max_seconds >= 0:
            from gshoi.errors import GshoiError

            raise GshoiError(f"--max-seconds must be ≥ 0, got {max_seconds}")
        self.max_seconds = None if max_seconds is None else float(max_seconds)
        self.start = time.monotonic()
        self._cancel = threading.Event()
        self.reason: str | None = None

    @classmethod
    def of(cls, value: Deadline | float | None) -> Deadline:
        """A Deadline from a Deadline (itself), a number of seconds or None (no limit)."""
        return value if isinstance(value, Deadline) else cls(value)

    @property
    def limited(self) -> bool:
        """Whether anything can stop the work early (a limit is set); cancellation is always possible."""
        return self.max_seconds is not None

    def elapsed(self) -> float:
        return time.monotonic() - self.start

    def cancel(self, reason: str = "cancelled") -> None:
        """Ask the work to stop at its next safe point (thread- and signal-safe)."""
        self.reason = self.reason or reason
        self._cancel.set()

    def expired(self) -> bool:
        """True once the limit has passed or :meth:`cancel` was called."""
        if self._cancel.is_set():
            return True
        if self.max_seconds is not None and self.elapsed() >= self.max_seconds:
            self.reason = self.reason or f"--max-seconds {self.max_seconds:g} reached"
            return True
        return False


@contextlib.contextmanager
def stop_on_signals(deadline: Deadline, signals=(signal.SIGTERM,)) -> Iterator[Deadline]:
    """While inside, the given signals (default SIGTERM) cancel ``deadline`` instead of killing the
    process; previous handlers are restored on exit. A no-op off the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield deadline
        return
    old = {}
    for sig in signals:
        name = signal.Signals(sig).name
        old[sig] = signal.signal(sig, lambda *_a, _n=name: deadline.cancel(f"{_n} received"))
    try:
        yield deadline
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
