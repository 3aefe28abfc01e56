"""LucidGloves (and other OpenGloves-firmware gloves) over serial, with pyserial.

**Wire format** (115200 8N1, one ASCII line per sample, ``\\n``-terminated), as written by
the LucidGloves firmware and read by the OpenGloves driver:

* *Alpha encoding*: a key (one capital letter, or a long key in parentheses) followed by
  digits. ``A``–``E`` finger curls (thumb, index, middle, ring, pinky); ``F``/``G`` joystick
  x/y; ``P`` analog trigger; ``H`` joystick click, ``I`` trigger button, ``J`` A button,
  ``K`` B button, ``L`` grab gesture, ``M`` pinch gesture, ``N`` menu, ``O`` calibrate —
  buttons are bare letters, present only while pressed; ``(AB)``–``(EB)`` finger splay;
  ``(AAA)``…``(EAD)`` per-joint curls (finger letter, ``A``, joint letter A–D). Example:
  ``A0B512C1023D700E650F511G512P0HI(AB)512(BB)480\\n``.
* *Legacy encoding*: ``&``-separated integers ``thumb&index&middle&ring&pinky&joyX&joyY&
  joyClick&trigger&A&B&grab&pinch``.
* Values are 0…1023 on AVR boards and 0…4095 on ESP32 boards (``ANALOG_MAX``). Curl is
  value / max; splay and joystick are 2·value/max − 1 (the driver's conventions). Unless
  ``esp32`` or ``max_value`` is given, the reader detects the range from the data: it starts
  as AVR and switches to ESP32 (once, for good) when at least 8 of the last 16 well-formed
  lines carry a value in 1024…4095 — one noisy line never switches it.
* Host → glove force feedback: ``A<thumb>B<index>C<middle>D<ring>E<pinky>\\n`` with
  0 (free) … 1000 (fully restrained); legacy gloves take ``t&i&m&r&p\\n``.

Parsing is strict: a line that does not match the grammar, repeats a key (what a
truncated line glued to the next one looks like), lacks a finger or carries a value
outside 0…max is skipped and counted (``malformed`` / ``out_of_range``). Per-finger
min/max calibration (fixed, loaded from JSON, or learnt on the fly like the firmware's
MinMaxCalibration) maps raw values to curls; the finger-coupling model of
:mod:`hardware.trackers.coupling` turns curls and splay into a pose and OpenHand FK into
keypoints (in the hand's canonical frame unless a wrist pose is given: a glove does not
know where the hand is).
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import FileFormatError, GshoiError, MissingFileError, ShapeError, require
from hardware.errors import DeviceError
from hardware.trackers.base import Tracker
from hardware.trackers.coupling import FingerCoupling, GlovePoser

log = logging.getLogger(__name__)

AVR_MAX = 1023
ESP32_MAX = 4095
FINGER_KEYS = "ABCDE"
#: Button letters of the alpha encoding → names.
BUTTONS = {
    "H": "joy_click",
    "I": "trigger",
    "J": "a",
    "K": "b",
    "L": "grab",
    "M": "pinch",
    "N": "menu",
    "O": "calibrate",
}
LEGACY_BUTTONS = ("joy_click", "trigger", "a", "b", "grab", "pinch")
_TOKEN = re.compile(r"(\([A-Z]{2,3}\)|[A-Z])(\d*)", re.ASCII)
_LINE = re.compile(r"(?:(?:\([A-Z]{2,3}\)|[A-Z])\d*)+", re.ASCII)
_LEGACY_FIELD = re.compile(r"-?\d+", re.ASCII)
MAX_LINE = 512
#: Range detection: switch to ESP32 when this many of the last DETECT_WINDOW lines are above AVR_MAX.
DETECT_WINDOW = 16
DETECT_HIGH = 8
#: Warn (once) after this many out-of-range lines in a row.
OUT_OF_RANGE_STREAK = 50


class GloveParseError(ValueError):
    """A line that cannot be used; ``kind`` is the counter it goes to; ``value`` the offending
    value of an out-of-range line."""

    def __init__(self, message: str, kind: str = "malformed", value: float | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.value = value


@dataclass
class GloveReading:
    """One parsed line, raw values (0…max); NaN where the line did not say."""

    fingers: np.ndarray  # [5]
    splay: np.ndarray  # [5]
    joints: np.ndarray  # [5, 4] per-joint curls
    joystick: np.ndarray  # [2]
    trigger: float
    buttons: frozenset[str] = field(default_factory=frozenset)


def _value(key: str, digits: str, max_value: int) -> float:
    if not digits:
        raise GloveParseError(f"key {key} has no value")
    if len(digits) > 12:
        raise GloveParseError(f"{key} has a {len(digits)}-digit value", "out_of_range", math.inf)
    v = int(digits)
    if v > max_value:
        raise GloveParseError(f"{key}={v} exceeds the range 0…{max_value}", "out_of_range", v)
    return float(v)


def parse_alpha(line: str, max_value: int = AVR_MAX) -> GloveReading:
    """Parse an alpha-encoded line (without or with its trailing newline)."""
    line = line.strip()
    if not _LINE.fullmatch(line):
        raise GloveParseError(f"not an alpha-encoded line: {line[:40]!r}")
    fingers = np.full(5, np.nan)
    splay = np.full(5, np.nan)
    joints = np.full((5, 4), np.nan)
    joystick = np.full(2, np.nan)
    trigger = math.nan
    buttons: set[str] = set()
    seen: set[str] = set()
    for key, digits in _TOKEN.findall(line):
        if key in seen:
            raise GloveParseError(f"key {key} appears twice (truncated line?)")
        seen.add(key)
        if len(key) == 1 and key in FINGER_KEYS:
            fingers[FINGER_KEYS.index(key)] = _value(key, digits, max_value)
        elif key in "FG" and len(key) == 1:
            joystick["FG".index(key)] = _value(key, digits, max_value)
        elif key == "P":
            trigger = _value(key, digits, max_value)
        elif key in BUTTONS:
            buttons.add(BUTTONS[key])
        elif len(key) == 4 and key[2] == "B" and key[1] in FINGER_KEYS:  # (AB) … (EB)
            splay[FINGER_KEYS.index(key[1])] = _value(key, digits, max_value)
        elif len(key) == 5 and key[1] in FINGER_KEYS and key[2] == "A" and key[3] in "ABCD":
            joints[FINGER_KEYS.index(key[1]), "ABCD".index(key[3])] = _value(key, digits, max_value)
        else:
            log.debug("ignoring unknown LucidGloves key %s", key)
    if np.isnan(fingers).any():
        missing = [FINGER_KEYS[i] for i in np.flatnonzero(np.isnan(fingers))]
        raise GloveParseError(f"line lacks finger keys {missing}")
    return GloveReading(fingers, splay, joints, joystick, trigger, frozenset(buttons))


def parse_legacy(line: str, max_value: int = AVR_MAX) -> GloveReading:
    """Parse a legacy ``&``-separated line (5 fingers, then optional joystick and buttons)."""
    parts = line.strip().split("&")
    if not 5 <= len(parts) <= 13:
        raise GloveParseError(f"legacy line has {len(parts)} fields, expected 5…13")
    bad = [p for p in parts if not _LEGACY_FIELD.fullmatch(p)]
    if bad:
        raise GloveParseError(f"legacy field is not an integer: {bad[0][:20]!r}")
    values = [int(p) for p in parts]
    analog = values[:7]
    if any(v < 0 or v > max_value for v in analog):
        worst = max(analog, key=lambda v: v - max_value if v > max_value else -v)
        raise GloveParseError(f"legacy value outside 0…{max_value}: {analog}", "out_of_range", worst)
    if any(v not in (0, 1) for v in values[7:]):
        raise GloveParseError(f"legacy button field is not 0/1: {values[7:]}")
    joystick = np.array([float(v) for v in values[5:7]] + [math.nan] * (2 - len(values[5:7])))
    buttons = frozenset(name for name, v in zip(LEGACY_BUTTONS, values[7:], strict=False) if v)
    return GloveReading(
        np.array(values[:5], dtype=np.float64),
        np.full(5, np.nan),
        np.full((5, 4), np.nan),
        joystick,
        math.nan,
        buttons,
    )


def parse_glove_line(line: bytes | str, max_value: int = AVR_MAX, encoding: str = "auto") -> GloveReading:
    """Parse one line; ``encoding`` "alpha", "legacy" or "auto" (``&`` means legacy)."""
    if isinstance(line, bytes):
        if len(line) > MAX_LINE:
            raise GloveParseError(f"line of {len(line)} bytes is longer than {MAX_LINE}")
        try:
            line = line.decode("ascii")
        except UnicodeDecodeError as exc:
            raise GloveParseError("line is not ASCII") from exc
    if encoding == "legacy" or (encoding == "auto" and "&" in line):
        return parse_legacy(line, max_value)
    return parse_alpha(line, max_value)


def encode_force_feedback(values, legacy: bool = False) -> bytes:
    """Force-feedback command for five fingers (thumb … pinky), each 0 (free) … 1000.

    Values are clamped to 0…1000 and rounded; NaN or Inf (an unknown force) become 0, so
    a bad upstream number never locks a finger.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.shape != (5,):
        raise ShapeError(f"force feedback needs 5 values (thumb … pinky), got {v.shape[0]}")
    v = np.where(np.isfinite(v), v, 0.0)
    ints = np.rint(np.clip(v, 0.0, 1000.0)).astype(int)
    if legacy:
        return ("&".join(str(i) for i in ints) + "\n").encode("ascii")
    return ("".join(f"{k}{i}" for k, i in zip(FINGER_KEYS, ints, strict=True)) + "\n").encode("ascii")


class GloveCalibration:
    """Per-finger min/max of raw curl values → curls in [0, 1].

    ``auto=True`` widens min/max with every reading (a sweep of each finger calibrates,
    like the firmware's MinMaxCalibration); until a finger has moved over ``min_span`` of
    the range its curl is value / max.
    """

    def __init__(
        self,
        lo=None,
        hi=None,
        *,
        max_value: int = AVR_MAX,
        auto: bool = False,
        min_span: float = 0.05,
    ) -> None:
        self.max_value = int(max_value)
        self.auto = bool(auto)
        self.min_span = float(min_span) * self.max_value
        self.lo = np.full(5, np.inf) if lo is None else np.asarray(lo, dtype=np.float64).copy()
        self.hi = np.full(5, -np.inf) if hi is None else np.asarray(hi, dtype=np.float64).copy()
        if self.lo.shape != (5,) or self.hi.shape != (5,):
            raise GshoiError("glove calibration needs 5 min and 5 max values (thumb … pinky)")

    def rescale(self, max_value: int) -> None:
        """Switch the ADC range (AVR → ESP32); the learnt raw min/max stay as they are."""
        self.min_span *= int(max_value) / self.max_value
        self.max_value = int(max_value)

    def update(self, raw: np.ndarray) -> None:
        if self.auto:
            self.lo = np.minimum(self.lo, raw)
            self.hi = np.maximum(self.hi, raw)

    def apply(self, raw: np.ndarray) -> np.ndarray:
        """raw: [5] → curls [5] in [0, 1]."""
        span = self.hi - self.lo
        ok = np.isfinite(span) & (span >= self.min_span)
        curl = np.where(
            ok, (raw - np.where(ok, self.lo, 0.0)) / np.where(ok, span, 1.0), raw / self.max_value
        )
        return np.clip(curl, 0.0, 1.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe: a bound not seen yet (auto mode) is None."""

        def clean(a: np.ndarray) -> list[float | None]:
            return [float(v) if np.isfinite(v) else None for v in a]

        return {"min": clean(self.lo), "max": clean(self.hi), "max_value": self.max_value, "auto": self.auto}

    def save(self, path: str | Path) -> Path:
        from gshoi.io import atomic_write

        return atomic_write(path, json.dumps(self.to_dict(), indent=1))

    @classmethod
    def load(cls, path: str | Path) -> GloveCalibration:
        path = Path(path)
        if not path.exists():
            raise MissingFileError(f"glove calibration {path} does not exist")
        try:
            d = json.loads(path.read_text())
            lo = [np.inf if v is None else float(v) for v in d["min"]]
            hi = [-np.inf if v is None else float(v) for v in d["max"]]
            return cls(lo, hi, max_value=int(d.get("max_value", AVR_MAX)), auto=bool(d.get("auto", False)))
        except (ValueError, KeyError, TypeError) as exc:
            raise FileFormatError(
                f"{path}: expected JSON with 'min' and 'max' lists of 5 numbers ({exc})"
            ) from exc


class LucidGlovesTracker(Tracker):
    """LucidGloves reader.

    Args:
        port, baud: serial port and rate (115200 for LucidGloves).
        esp32: True for an ESP32 board (values 0…4095), False for AVR (0…1023); None (default)
            detects the range from the data (see the module docstring) unless ``max_value``
            or a calibration file fixes it; ``max_value`` overrides.
        encoding: "alpha", "legacy" or "auto".
        calibration: None (values are already calibrated by the firmware), "auto" (learn
            min/max), a JSON path, or a :class:`GloveCalibration`.
        coupling: the finger-coupling parameters.
        global_orient, trans: where the FK hand is placed (axis-angle [3], wrist [3] m).
        serial_factory: ``factory(port, baud, timeout=...)`` → a pyserial-like object
            (tests inject flaky ports; default ``serial.Serial``).
        backoff, max_backoff: re-open delays (s) after the port fails (doubling from
            ``backoff``; ``max_backoff`` bounds how long a glove that is back waits).
    """

    source = "lucidgloves"

    def __init__(
        self,
        port: str,
        baud: int = 115200,
        *,
        side: str = "right",
        esp32: bool | None = None,
        max_value: int | None = None,
        encoding: str = "auto",
        calibration: GloveCalibration | str | None = None,
        coupling: FingerCoupling | None = None,
        global_orient=None,
        trans=None,
        serial_factory: Callable[..., Any] | None = None,
        read_timeout: float = 0.05,
        backoff: float = 0.1,
        max_backoff: float = 0.5,
        stale_after: float = 0.25,
    ) -> None:
        super().__init__(side=side, stale_after=stale_after)
        if side == "any":
            raise GshoiError("a glove is worn on one hand: side must be 'right' or 'left'")
        if encoding not in ("alpha", "legacy", "auto"):
            raise GshoiError(f"LucidGloves encoding must be 'alpha', 'legacy' or 'auto', got {encoding!r}")
        self.port, self.baud = str(port), int(baud)
        self.encoding = encoding
        if isinstance(calibration, (str, Path)) and calibration != "auto":
            calibration = GloveCalibration.load(calibration)
        if max_value is not None:
            self.max_value, self.range_mode = int(max_value), "fixed"
        elif esp32 is not None:
            self.max_value, self.range_mode = (ESP32_MAX if esp32 else AVR_MAX), "fixed"
        elif isinstance(calibration, GloveCalibration):  # a calibration knows its board's range
            self.max_value, self.range_mode = calibration.max_value, "fixed"
        else:
            self.max_value, self.range_mode = AVR_MAX, "auto"
        if not self.max_value > 0:
            raise GshoiError(f"LucidGloves max_value must be positive, got {self.max_value}")
        self._own_calibration = not isinstance(calibration, GloveCalibration)
        if calibration is None:
            calibration = GloveCalibration(
                np.zeros(5), np.full(5, float(self.max_value)), max_value=self.max_value
            )
        elif calibration == "auto":
            calibration = GloveCalibration(max_value=self.max_value, auto=True)
        self.calibration: GloveCalibration = calibration
        self.poser = GlovePoser(side, coupling, global_orient, trans)
        self.read_timeout = float(read_timeout)
        self.backoff, self.max_backoff = float(backoff), float(max_backoff)
        self._factory = serial_factory
        self._ser = None
        self._write_lock = threading.Lock()
        self._buf = b""
        self._discarding = False  # inside a runaway line: drop bytes until the next newline
        self._legacy_seen = False
        self._detect: deque[bool] = deque(maxlen=DETECT_WINDOW)
        self._oor_streak = 0
        self._warned_range = False
        self._extra: dict[str, Any] = {
            "lines": 0,
            "ff_sent": 0,
            "port": self.port,
            "max_value": self.max_value,
            "range": self.range_mode,
            "range_detected": None,
            "max_raw_seen": None,
        }

    # -- serial ---------------------------------------------------------------------------
    def _make_serial(self):
        if self._factory is not None:
            return self._factory(self.port, self.baud, timeout=self.read_timeout)
        serial = require("serial", "hardware")
        return serial.Serial(self.port, self.baud, timeout=self.read_timeout)

    def _open(self) -> None:
        try:
            self._ser = self._make_serial()
        except (OSError, ValueError) as exc:  # serial.SerialException is an OSError
            raise DeviceError(
                f"cannot open the LucidGloves serial port {self.port!r} at {self.baud} baud: {exc}; "
                "check the cable, the port name and your permission (e.g. the dialout group)"
            ) from exc
        self._reset_input()
        self._set_connected(True)

    def _reset_input(self) -> None:
        reset = getattr(self._ser, "reset_input_buffer", None)
        if reset is not None:
            try:
                reset()
            except OSError:
                pass
        self._buf = b""

    def _close_device(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except OSError:
                pass

    def _extra_stats(self) -> dict[str, Any]:
        out = {**self._extra, "calibration": self.calibration.to_dict()}
        hint = self.range_hint()
        if hint:
            out["hint"] = hint
        return out

    def range_hint(self) -> str | None:
        """What to pass when lines are rejected for their range (None when nothing is wrong)."""
        seen = self._extra["max_raw_seen"]
        oor = self._counts["out_of_range"]
        if not oor or seen is None or seen <= self.max_value or self._counts["frames"] > 10 * oor:
            return None
        where = f"{oor} line(s) had values above {self.max_value} (up to {seen:g})"
        if self.max_value == AVR_MAX and seen <= ESP32_MAX:
            return f"{where}: an ESP32 glove sends 0-4095: pass ?esp32=true"
        return f"{where}: pass ?max_value=N with the largest value your glove sends"

    def _set_range(self, max_value: int) -> None:
        """Switch the ADC range (auto detection); rebuild or rescale the calibration we made."""
        old, self.max_value = self.max_value, int(max_value)
        if self._own_calibration:
            if self.calibration.auto:
                self.calibration.rescale(self.max_value)
            else:
                self.calibration = GloveCalibration(
                    np.zeros(5), np.full(5, float(self.max_value)), max_value=self.max_value
                )
        self._extra["max_value"] = self.max_value
        self._extra["range_detected"] = "esp32" if self.max_value == ESP32_MAX else "avr"
        log.info(
            "LucidGloves on %s: %d of the last %d lines carry values in %d…%d: an ESP32 glove (0…%d); "
            "pass ?esp32=true to skip the detection",
            self.port,
            sum(self._detect),
            len(self._detect),
            old + 1,
            ESP32_MAX,
            ESP32_MAX,
        )

    def _reopen(self) -> bool:
        delay = self.backoff
        while not self._stop.is_set():
            try:
                self._ser = self._make_serial()
                self._reset_input()
                self._count("reconnects")
                self._set_connected(True)
                return True
            except (OSError, ValueError) as exc:
                self._error(exc)
                if self._stop.wait(delay):
                    return False
                delay = min(2.0 * delay, self.max_backoff)
        return False

    def _run(self) -> None:
        while not self._stop.is_set():
            ser = self._ser
            try:
                if ser is None:
                    raise OSError("port closed")
                waiting = getattr(ser, "in_waiting", 0) or 0
                chunk = ser.read(max(1, min(int(waiting), 4096)))
            except (OSError, ValueError, TypeError) as exc:  # SerialException, a vanished fd
                if self._stop.is_set():
                    return
                self._count("disconnects")
                self._error(exc)
                self._set_connected(False)
                log.info("LucidGloves port %s failed (%s); re-opening", self.port, exc)
                self._close_device()
                if not self._reopen():
                    return
                continue
            if chunk:
                self.feed(chunk)

    def feed(self, chunk: bytes) -> None:
        """Add raw bytes from the port; complete lines are parsed and published.

        A line longer than ``MAX_LINE`` without a newline is one ``malformed`` message: its
        bytes are dropped up to the next newline (its tail is never parsed as a line)."""
        self._buf += chunk
        *lines, self._buf = self._buf.split(b"\n")
        if lines and self._discarding:  # the newline that ends the runaway line came
            lines.pop(0)
            self._discarding = False
        if self._discarding:
            self._buf = b""
        elif len(self._buf) > MAX_LINE:  # a newline never came: drop the runaway line
            self._count("messages")
            self._extra["lines"] += 1
            self._count("malformed")
            self._buf = b""
            self._discarding = True
        for line in lines:
            self._handle(self.handle_line, line)

    def _analog_max(self, reading: GloveReading) -> float:
        values = np.concatenate(
            [reading.fingers, reading.splay, reading.joints.ravel(), reading.joystick, [reading.trigger]]
        )
        return float(np.nanmax(values))

    def _rejected(self, kind: str, value: float | None) -> None:
        self._count(kind)
        if kind != "out_of_range":
            return
        if value is not None:
            seen = self._extra["max_raw_seen"]
            self._extra["max_raw_seen"] = float(value) if seen is None else max(seen, float(value))
        self._oor_streak += 1
        if self._oor_streak >= OUT_OF_RANGE_STREAK and not self._warned_range:
            self._warned_range = True
            log.warning("LucidGloves on %s: %s", self.port, self.range_hint() or "lines out of range")

    def handle_line(self, line: bytes) -> None:
        line = line.rstrip(b"\r")
        if not line.strip():
            return
        self._count("messages")
        self._extra["lines"] += 1
        detecting = self.range_mode == "auto" and self._extra["range_detected"] is None
        try:
            reading = parse_glove_line(line, ESP32_MAX if detecting else self.max_value, self.encoding)
        except GloveParseError as exc:
            self._rejected(exc.kind, exc.value)
            log.debug("skipping glove line %r: %s", line[:60], exc)
            return
        if detecting:
            top = self._analog_max(reading)
            self._detect.append(top > self.max_value)
            if top > self.max_value:
                if sum(self._detect) < DETECT_HIGH:
                    self._rejected("out_of_range", top)
                    return
                self._set_range(ESP32_MAX)
        self._oor_streak = 0
        self._legacy_seen = self._legacy_seen or b"&" in line
        self.calibration.update(reading.fingers)
        curls = self.calibration.apply(reading.fingers)
        splay = np.where(np.isfinite(reading.splay), 2.0 * reading.splay / self.max_value - 1.0, np.nan)
        joints = reading.joints[:, :3] / self.max_value
        joy = 2.0 * reading.joystick / self.max_value - 1.0
        kp, pose = self.poser(curls, np.nan_to_num(splay, nan=0.0), joints)
        data = {
            "curls": curls,
            "splay": splay,
            "joystick": joy,
            "trigger": reading.trigger / self.max_value,
            "buttons": sorted(reading.buttons),
            "raw": reading.fingers,
            "pose": pose,
        }
        self._publish(kp, 1.0, self.side, data=data)

    # -- force feedback -------------------------------------------------------------------
    def send_force_feedback(self, values) -> bytes:
        """Write a force-feedback command (five values 0…1000); returns the bytes sent."""
        msg = encode_force_feedback(
            values, legacy=self.encoding == "legacy" or (self.encoding == "auto" and self._legacy_seen)
        )
        with self._write_lock:
            ser = self._ser
            if ser is None:
                raise DeviceError(
                    f"LucidGloves port {self.port} is not open: connect() first, or the glove is "
                    "disconnected and the reader is re-opening it"
                )
            try:
                ser.write(msg)
                flush = getattr(ser, "flush", None)
                if flush is not None:
                    flush()
            except (OSError, ValueError) as exc:  # unplugged between the check and the write
                raise DeviceError(
                    f"cannot send force feedback to the LucidGloves port {self.port}: {exc} "
                    "(disconnected? the reader re-opens it; try again)"
                ) from exc
        self._extra["ff_sent"] += 1
        return msg

    def wait_lines(self, n: int, timeout: float = 2.0) -> bool:
        """Block until ``n`` more lines were received (test and tooling helper)."""
        target = self._extra["lines"] + n
        deadline = time.monotonic() + timeout
        while self._extra["lines"] < target and time.monotonic() < deadline:
            time.sleep(0.005)
        return self._extra["lines"] >= target
