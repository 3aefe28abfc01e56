"""The servo-hand interface: one context manager for every robot hand that gshoi drives.

``with open_servo("dynamixel:/dev/ttyUSB0", "configs/leap_hand.yaml") as hand:`` (see
:mod:`hardware.servo.factory`) connects and enables torque; leaving the block, an exception,
SIGINT or SIGTERM disables torque (signal handlers are restored afterwards). ``hand.send(q)``
never puts a NaN, an infinity, a huge value, an out-of-limit angle or a jump larger than
``max_step_rad`` on the wire: it returns the command actually in effect. ``hand.read()``
returns present position/velocity/current.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from gshoi.errors import ShapeError
from hardware.errors import DeviceError

from .config import ServoConfig

log = logging.getLogger(__name__)

__all__ = ["CommandFilter", "FilterResult", "ServoHand", "ServoState"]


@dataclass
class ServoState:
    """Present state in joint order. Values of servos that stopped answering are their last known ones."""

    position: np.ndarray  # [J] rad, joint frame (0 = flat hand)
    velocity: np.ndarray  # [J] rad/s
    current: np.ndarray  # [J] mA (sign follows the joint direction)
    alive: np.ndarray | None = None  # [J] bool: answered this read
    timestamp: float = field(default_factory=time.monotonic)


@dataclass
class FilterResult:
    command: np.ndarray  # [J] safe command, rad
    rejected: np.ndarray  # [J] bool: NaN/Inf/huge, held at the last command
    clipped: np.ndarray  # [J] bool: outside the joint limits
    capped: np.ndarray  # [J] bool: step larger than max_step_rad


class CommandFilter:
    """Target → safe command: reject non-finite/huge values, clip to limits, cap the per-send step."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray, max_step: float, reject_abs: float) -> None:
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.max_step = float(max_step)
        self.reject_abs = float(reject_abs)

    def apply(self, target: np.ndarray, last: np.ndarray) -> FilterResult:
        """``target``, ``last``: [J] rad. ``last`` is the command in effect (inside the limits unless the
        hand started outside them, in which case the command walks back in at ``max_step`` per send)."""
        q = np.asarray(target, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            rejected = ~np.isfinite(q) | (np.abs(q) > self.reject_abs)
        q = np.where(rejected, last, q)
        clipped = ((q < self.lower) | (q > self.upper)) & ~rejected
        q = np.clip(q, self.lower, self.upper)
        delta = q - last
        capped = np.abs(delta) > self.max_step
        q = last + np.clip(delta, -self.max_step, self.max_step)
        return FilterResult(q, rejected, clipped, capped)


_COUNTERS = (
    "commands",
    "clipped",
    "clipped_joints",
    "step_capped",
    "step_capped_joints",
    "nonfinite_rejected",
    "nonfinite_rejected_joints",
    "reads",
)


class ServoHand(ABC):
    """Abstract servo hand. Subclasses implement ``_connect``, ``_disconnect``, ``_write_command``,
    ``_read_state`` and ``_emergency_stop``; this class owns the safety filter, stats and signals."""

    def __init__(self, config: ServoConfig) -> None:
        self.config = config
        self.filter = CommandFilter(config.lower, config.upper, config.max_step_rad, config.reject_abs_rad)
        self._command = np.zeros(config.num_joints)  # command in effect, rad
        self._counts = dict.fromkeys(_COUNTERS, 0)
        self._send_times: list[float] = []  # first and last send
        self._read_times: list[float] = []
        self.is_connected = False
        self.torque_enabled = False
        self._prev_handlers: dict[int, object] = {}

    # --- properties ------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.config.joint_names

    @property
    def num_joints(self) -> int:
        return self.config.num_joints

    @property
    def command(self) -> np.ndarray:
        """[J] rad: the command in effect (last one sent)."""
        return self._command.copy()

    # --- lifecycle -------------------------------------------------------------------------
    def connect(self) -> None:
        """Open the device, configure it and enable torque (holding the present position)."""
        if self.is_connected:
            return
        try:
            self._connect()
        except BaseException:
            self._safe_disconnect()
            raise
        self.is_connected = True

    def disconnect(self) -> None:
        """Disable torque and close. Safe to call twice."""
        if not self.is_connected and not self.torque_enabled:
            return
        self._safe_disconnect()

    def _safe_disconnect(self) -> None:
        try:
            self._disconnect()
        finally:
            self.is_connected = False
            self.torque_enabled = False

    def __enter__(self) -> ServoHand:
        self._install_signal_handlers()
        try:
            self.connect()
        except BaseException:
            self._restore_signal_handlers()
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.disconnect()
        finally:
            self._restore_signal_handlers()

    # --- signals ---------------------------------------------------------------------------
    def _install_signal_handlers(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # signal handlers can only be set from the main thread
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._prev_handlers[sig] = signal.getsignal(sig)
            signal.signal(sig, self._on_signal)

    def _restore_signal_handlers(self) -> None:
        for sig, prev in self._prev_handlers.items():
            signal.signal(sig, prev if prev is not None else signal.SIG_DFL)  # type: ignore[arg-type]
        self._prev_handlers.clear()

    def _on_signal(self, signum: int, frame) -> None:
        prev = self._prev_handlers.get(signum)
        if prev is signal.SIG_IGN:
            return
        log.warning("%s received: disabling torque", signal.Signals(signum).name)
        try:
            self._emergency_stop()
            self.torque_enabled = False
        except Exception:
            log.exception("emergency torque-off failed")
        if callable(prev):
            prev(signum, frame)  # Python's default SIGINT handler raises KeyboardInterrupt
        elif signum == signal.SIGINT:
            raise KeyboardInterrupt
        else:
            raise SystemExit(128 + signum)

    # --- commands --------------------------------------------------------------------------
    def send(self, joint_angles) -> np.ndarray:
        """Send ``joint_angles`` [J] rad (config joint order). Returns [J]: the command actually in
        effect after NaN/huge rejection (held), joint-limit clipping and the per-step cap."""
        if not self.is_connected:
            raise DeviceError(f"{type(self).__name__} is not connected; use it inside a `with` block")
        try:
            target = np.asarray(joint_angles, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"joint_angles must be {self.num_joints} numbers, got {joint_angles!r}") from exc
        if target.shape != (self.num_joints,):
            raise ShapeError(f"joint_angles must have shape [{self.num_joints}], got {list(target.shape)}")
        res = self.filter.apply(target, self._command)
        c = self._counts
        c["commands"] += 1
        active = self._active_mask()
        for key, mask in (
            ("clipped", res.clipped),
            ("step_capped", res.capped),
            ("nonfinite_rejected", res.rejected),
        ):
            n = int((mask & active).sum())
            c[key] += n > 0
            c[f"{key}_joints"] += n
        self._command = np.asarray(self._write_command(res.command), dtype=np.float64)
        now = time.perf_counter()
        self._send_times = [self._send_times[0] if self._send_times else now, now]
        return self._command.copy()

    def read(self) -> ServoState:
        """Present position/velocity/current of every joint."""
        if not self.is_connected:
            raise DeviceError(f"{type(self).__name__} is not connected; use it inside a `with` block")
        state = self._read_state()
        self._counts["reads"] += 1
        now = time.perf_counter()
        self._read_times = [self._read_times[0] if self._read_times else now, now]
        return state

    def stats(self) -> dict:
        """Counters and achieved rates (JSON-serialisable)."""
        out: dict = dict(self._counts)

        def hz(times: list[float], n: int) -> float:
            return round((n - 1) / (times[1] - times[0]), 2) if n > 1 and times[1] > times[0] else 0.0

        out["send_hz"] = hz(self._send_times, self._counts["commands"])
        out["read_hz"] = hz(self._read_times, self._counts["reads"])
        out.update(self._device_stats())
        return out

    def _device_stats(self) -> dict:
        return {}

    def _active_mask(self) -> np.ndarray:
        """[J] bool: joints whose commands reach the device (counters only count these)."""
        return np.ones(self.num_joints, dtype=bool)

    # --- for subclasses ----------------------------------------------------------------------
    @abstractmethod
    def _connect(self) -> None:
        """Open, configure, set ``self._command`` to the present position, enable torque."""

    @abstractmethod
    def _disconnect(self) -> None:
        """Disable torque and close; must not raise if the device is half-open."""

    @abstractmethod
    def _write_command(self, command: np.ndarray) -> np.ndarray:
        """Put a safe command [J] rad on the wire; return the command now in effect [J]."""

    @abstractmethod
    def _read_state(self) -> ServoState: ...

    @abstractmethod
    def _emergency_stop(self) -> None:
        """Disable torque as fast as possible (called from a signal handler)."""
