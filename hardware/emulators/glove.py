"""A LucidGloves glove on a pseudo-terminal, for tests and dry runs.

The emulator opens a pty pair (``os.openpty``), puts it in raw mode and writes one
LucidGloves line per sample to the master side at ``rate`` Hz; a host opens
:attr:`GloveEmulator.port` (``/dev/pts/N``) with pyserial exactly as it would open a
real glove's ``/dev/ttyUSB0``. Force-feedback lines the host writes back are read from
the master, parsed (``A..B..C..D..E..`` or legacy ``&``) and kept in
:attr:`GloveEmulator.force_feedback`.

The curls follow a *curl script*: a function of time (s) returning a :class:`GloveState`
(default :func:`sine_script`). Each finger's raw value spans only ``sensor_range`` of
the ADC range (a glove that is not calibrated end to end). Faults for tests: garbage
lines, truncated lines (cut short without their newline, so they run into the next
one), out-of-range values — each every N lines; raw bytes of the caller's choosing
(:meth:`GloveEmulator.inject`, written in order, also while paused, waiting for the host to
read rather than losing them); and unplugging: with ``link`` the glove is reached through a
stable symlink (like ``/dev/serial/by-id/…``), :meth:`GloveEmulator.unplug` closes the pty
and removes the link (the host's reads fail), :meth:`GloveEmulator.replug` opens a new pty
behind the same link.
"""

from __future__ import annotations

import logging
import math
import os
import re
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gshoi.errors import GshoiError

log = logging.getLogger(__name__)

_FF_ALPHA = re.compile(rb"^A(\d+)B(\d+)C(\d+)D(\d+)E(\d+)$")
_FF_LEGACY = re.compile(rb"^(\d+)&(\d+)&(\d+)&(\d+)&(\d+)$")
_BUTTON_LETTERS = {
    "joy_click": "H",
    "trigger": "I",
    "a": "J",
    "b": "K",
    "grab": "L",
    "pinch": "M",
    "menu": "N",
    "calibrate": "O",
}
_LEGACY_ORDER = ("joy_click", "trigger", "a", "b", "grab", "pinch")
HISTORY = 100_000  # lines / force-feedback commands kept


@dataclass
class GloveState:
    """What the glove measures at one instant (normalised units)."""

    curls: np.ndarray  # [5] in [0, 1], thumb … pinky
    splay: np.ndarray = field(default_factory=lambda: np.zeros(5))  # [5] in [−1, 1]
    joystick: tuple[float, float] = (0.0, 0.0)  # each in [−1, 1]
    buttons: frozenset[str] = frozenset()


CurlScript = Callable[[float], GloveState]


def sine_script(period: float = 2.0, splay_amp: float = 0.3) -> CurlScript:
    """Each finger opens and closes with ``period`` s, phase-shifted thumb → pinky."""

    def script(t: float) -> GloveState:
        ph = 2.0 * np.pi * (t / period - 0.1 * np.arange(5))
        curls = 0.5 - 0.5 * np.cos(ph)
        splay = splay_amp * np.sin(ph)
        buttons = frozenset({"trigger"}) if curls[1] > 0.8 else frozenset()
        return GloveState(curls, splay, (math.sin(t), math.cos(t)), buttons)

    return script


def constant_script(curls, splay=None) -> CurlScript:
    """A glove held still."""
    c = np.asarray(curls, dtype=np.float64)
    s = np.zeros(5) if splay is None else np.asarray(splay, dtype=np.float64)
    return lambda t: GloveState(c.copy(), s.copy())


class GloveEmulator:
    """Emulated LucidGloves glove.

    Args:
        script: the curl script (default :func:`sine_script`).
        esp32: ADC range 0…4095 (ESP32) instead of 0…1023 (AVR).
        rate: lines per second.
        encoding: "alpha" or "legacy".
        splay: include ``(AB)``… splay fields (alpha only).
        sensor_range: (lo, hi) fractions of the ADC range a finger's sensor spans, either one
            pair or [5, 2] per finger.
        garbage_every, truncate_every, out_of_range_every: fault injection every N lines.
        max_lines: stop after this many lines (None: until stopped).
        start_paused: write nothing until :meth:`resume` (lets a host open the port first).
        link: a path made a symlink to the pty (the host opens it; see :meth:`unplug`).
    """

    def __init__(
        self,
        script: CurlScript | None = None,
        *,
        esp32: bool = False,
        rate: float = 100.0,
        encoding: str = "alpha",
        splay: bool = True,
        sensor_range=(0.0, 1.0),
        garbage_every: int = 0,
        truncate_every: int = 0,
        out_of_range_every: int = 0,
        seed: int = 0,
        max_lines: int | None = None,
        start_paused: bool = False,
        link: str | Path | None = None,
    ) -> None:
        if encoding not in ("alpha", "legacy"):
            raise GshoiError(f"glove emulator encoding must be 'alpha' or 'legacy', got {encoding!r}")
        if not rate > 0:
            raise GshoiError(f"glove emulator rate must be positive, got {rate}")
        self.script = script or sine_script()
        self.max_value = 4095 if esp32 else 1023
        self.rate = float(rate)
        self.encoding = encoding
        self.splay = bool(splay)
        sr = np.asarray(sensor_range, dtype=np.float64)
        self.sensor_range = np.broadcast_to(sr, (5, 2)).copy()
        self.garbage_every = int(garbage_every)
        self.truncate_every = int(truncate_every)
        self.out_of_range_every = int(out_of_range_every)
        self.max_lines = max_lines
        self.rng = np.random.default_rng(seed)
        # Recent history for tests and tools (bounded: an emulator may run for hours).
        self.force_feedback: list[list[int]] = []
        self.received = b""
        self.sent_lines: list[bytes] = []
        self.stats = {
            "lines": 0,
            "garbage": 0,
            "truncated": 0,
            "out_of_range": 0,
            "overflow": 0,
            "ff_bad": 0,
            "injected": 0,
            "unplugs": 0,
        }
        self._master = self._slave = -1
        self.port = ""
        self.link = None if link is None else Path(link)
        self._fd_lock = threading.RLock()  # the fds change on unplug/replug
        self._plugged = threading.Event()
        self._inject: deque[bytes] = deque()
        self._stop = threading.Event()
        self._running = threading.Event()
        if not start_paused:
            self._running.set()
        self._thread: threading.Thread | None = None
        self._inbuf = b""

    # -- encoding -------------------------------------------------------------------------
    def raw_values(self, state: GloveState) -> np.ndarray:
        """[5] raw ADC values of a state's curls through each finger's sensor range."""
        lo, hi = self.sensor_range[:, 0], self.sensor_range[:, 1]
        frac = lo + (hi - lo) * np.clip(state.curls, 0.0, 1.0)
        return np.rint(frac * self.max_value).astype(int)

    def encode(self, state: GloveState) -> bytes:
        """One line (with its newline) for a state."""
        m = self.max_value
        f = self.raw_values(state)
        jx, jy = (round((v + 1.0) * 0.5 * m) for v in state.joystick)
        jx, jy = min(max(jx, 0), m), min(max(jy, 0), m)
        if self.encoding == "legacy":
            fields = [*f.tolist(), jx, jy] + [int(b in state.buttons) for b in _LEGACY_ORDER]
            return ("&".join(str(v) for v in fields) + "\n").encode()
        trigger = max(0, (int(f[1]) - m // 2) * 2)  # the firmware's analog trigger from the index
        text = "".join(f"{k}{v}" for k, v in zip("ABCDE", f.tolist(), strict=True))
        text += f"F{jx}G{jy}P{min(trigger, m)}"
        text += "".join(_BUTTON_LETTERS[b] for b in sorted(state.buttons) if b in _BUTTON_LETTERS)
        if self.splay:
            s = np.rint((np.clip(state.splay, -1.0, 1.0) + 1.0) * 0.5 * m).astype(int)
            text += "".join(f"({k}B){v}" for k, v in zip("ABCDE", s.tolist(), strict=True))
        return (text + "\n").encode()

    def _faulty(self, line: bytes, n: int) -> bytes:
        if self.garbage_every and n % self.garbage_every == 0:
            self.stats["garbage"] += 1
            junk = self.rng.integers(0, 256, size=int(self.rng.integers(4, 40)), dtype=np.uint8).tobytes()
            return junk.replace(b"\n", b"") + b"\n"
        if self.truncate_every and n % self.truncate_every == 0:
            self.stats["truncated"] += 1
            return line[: int(self.rng.integers(2, max(3, int(0.6 * len(line)))))]  # no newline
        if self.out_of_range_every and n % self.out_of_range_every == 0:
            self.stats["out_of_range"] += 1
            bad = self.max_value + 1 + int(self.rng.integers(0, self.max_value))
            if self.encoding == "legacy":
                parts = line.rstrip(b"\n").split(b"&")
                parts[int(self.rng.integers(0, 5))] = str(bad).encode()
                return b"&".join(parts) + b"\n"
            k = "ABCDE"[int(self.rng.integers(0, 5))]
            return re.sub(rf"{k}\d+".encode(), f"{k}{bad}".encode(), line, count=1)
        return line

    # -- lifecycle ------------------------------------------------------------------------
    def _open_pty(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no newline translation, like a USB CDC port
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._inbuf = b""
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            tmp.unlink(missing_ok=True)
            os.symlink(self.port, tmp)
            os.replace(tmp, self.link)  # atomic: the link never points nowhere
        self._plugged.set()

    def _close_pty(self) -> None:
        with self._fd_lock:
            self._plugged.clear()
            for fd in (self._master, self._slave):
                if fd >= 0:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = -1
            if self.link is not None:
                self.link.unlink(missing_ok=True)

    def start(self) -> GloveEmulator:
        self._open_pty()
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="glove-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self._close_pty()

    def unplug(self) -> None:
        """Pull the cable: the pty closes (the host's reads fail) and the link disappears."""
        self._close_pty()
        self.stats["unplugs"] += 1

    def replug(self) -> None:
        """Plug it back: a new pty behind the same :attr:`link` (the device node changes)."""
        with self._fd_lock:
            if not self._plugged.is_set():
                self._open_pty()

    @property
    def plugged(self) -> bool:
        return self._plugged.is_set()

    def inject(self, lines: Iterable[bytes]) -> int:
        """Queue raw bytes (normally whole lines, newline included) to write in order before the
        next scripted line, even while paused; returns how many were queued."""
        n = len(self._inject)
        self._inject.extend(bytes(b) for b in lines)
        return len(self._inject) - n

    @property
    def pending(self) -> int:
        """Injected chunks not written yet."""
        return len(self._inject)

    def __enter__(self) -> GloveEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def spec(self) -> str:
        """The tracker spec that reads this glove (through :attr:`link` when there is one)."""
        opts = "?esp32=true" if self.max_value == 4095 else ""
        return f"lucidgloves:{self.link or self.port}@115200{opts}"

    def pause(self) -> None:
        self._running.clear()

    def resume(self) -> None:
        self._running.set()

    @property
    def done(self) -> bool:
        """True once ``max_lines`` lines were written."""
        return self.max_lines is not None and self.stats["lines"] + self.stats["overflow"] >= self.max_lines

    def _write_injected(self) -> None:
        """Write the injected chunks, waiting (up to 2 s each) for the host to read."""
        while self._inject and not self._stop.is_set() and self._plugged.is_set():
            chunk = self._inject[0]
            view, deadline = memoryview(chunk), time.monotonic() + 2.0
            while view and time.monotonic() < deadline:
                with self._fd_lock:
                    if not self._plugged.is_set():
                        return
                    try:
                        view = view[os.write(self._master, view) :]
                        continue
                    except BlockingIOError:
                        pass
                    except OSError:
                        return
                self._read_back(0.002)  # the host may be blocked writing force feedback
            if view:  # nobody reads: give up on this chunk, as on USB
                self.stats["overflow"] += 1
            else:
                self.stats["injected"] += 1
                self.sent_lines.append(chunk)
            self._inject.popleft()

    def _loop(self) -> None:
        t0 = time.monotonic()
        n = 0
        while not self._stop.is_set():
            if not self._plugged.is_set():
                time.sleep(0.005)
                t0 = time.monotonic() - n / self.rate
                continue
            self._write_injected()
            if (self.max_lines is not None and n >= self.max_lines) or not self._running.is_set():
                self._read_back(0.005 if self._inject else 0.02)
                t0 = time.monotonic() - n / self.rate  # keep the pace when resumed
                continue
            target = t0 + n / self.rate
            self._read_back(max(0.0, target - time.monotonic()))
            n += 1
            line = self._faulty(self.encode(self.script(time.monotonic() - t0)), n)
            with self._fd_lock:
                if not self._plugged.is_set():
                    continue
                try:
                    os.write(self._master, line)
                    self.sent_lines.append(line)
                    if len(self.sent_lines) > HISTORY:
                        del self.sent_lines[: HISTORY // 2]
                    self.stats["lines"] += 1
                except BlockingIOError:  # nobody reads the port: the line is lost, as on USB
                    self.stats["overflow"] += 1
                except OSError:
                    if self._plugged.is_set():
                        return

    def _read_back(self, timeout: float) -> None:
        with self._fd_lock:
            master = self._master
            try:
                if master < 0:
                    raise OSError("unplugged")
                ready, _, _ = select.select([master], [], [], timeout)
                if not ready:
                    return
                data = os.read(master, 4096)
            except (BlockingIOError, InterruptedError):
                return
            except (OSError, ValueError):  # EIO while no process has the slave open; unplugged
                ready = None
        if ready is None:
            time.sleep(timeout)
            return
        self.received = (self.received + data)[-64 * HISTORY :]
        self._inbuf += data
        *lines, self._inbuf = self._inbuf.split(b"\n")
        for raw in lines:
            raw = raw.strip(b"\r")
            m = _FF_ALPHA.match(raw) or _FF_LEGACY.match(raw)
            if m:
                self.force_feedback.append([int(g) for g in m.groups()])
                if len(self.force_feedback) > HISTORY:
                    del self.force_feedback[: HISTORY // 2]
            elif raw:
                self.stats["ff_bad"] += 1
