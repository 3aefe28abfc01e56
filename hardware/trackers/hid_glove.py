"""HID data gloves through hidapi (module ``hid``), described by a YAML report layout.

Many commercial and DIY gloves are plain USB HID devices sending fixed-size input
reports. A layout file says where each value sits and what it drives::

    name: my-glove
    report_length: 16        # bytes per read (including the report id byte, if any)
    report_id: 1             # optional: reports whose first byte differs are skipped
    side: right
    values:                  # value = raw · scale + bias
      - {name: index, offset: 1, type: u16le, scale: 0.000244140625, min: 0, max: 4095}
      - {name: thumb_abd, offset: 11, type: i16le, scale: 0.001}
    drives:                  # what each value moves
      - {value: index, curl: index}                           # curl 0…1 through the coupling model
      - {value: index_splay, splay: index}                    # splay −1…1
      - {value: thumb_abd, joint: thumb_cmc, axis: abduction, gain: 1.0, offset: 0.0}  # radians

Types: ``u8 i8 u16le i16le u16be i16be u32le i32le u32be i32be f32le f32be``. ``min``/
``max`` bound the *raw* value: a report outside them is skipped as ``out_of_range``;
a report of the wrong length or id is ``malformed``; a NaN float is ``nonfinite``.
Joint drives add ``gain · value + offset`` radians to one Euler angle (axis ``twist``,
``abduction`` or ``flexion``) of a MANO joint after the coupling model has run.
No virtual HID device exists on Linux CI: tests inject a transport object with
``read(size, timeout_ms) -> bytes | list[int]`` and ``close()`` (or a ``transport_factory``
that opens one, so that an unplugged glove can be re-opened).

A read that fails (the glove was unplugged) closes the transport and re-opens it with
backoff (0.1 s doubling to 0.5 s), so a glove that is plugged back in streams again within
about half a second; what ``read`` returns that is not 0…255 bytes counts as ``malformed``.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.config import finite_number, read_yaml, short_repr
from gshoi.errors import FileFormatError, require
from gshoi.hand.topology import FINGERS, MANO_JOINT_NAMES
from hardware.errors import DeviceError
from hardware.trackers.base import Tracker
from hardware.trackers.coupling import FingerCoupling, GlovePoser

log = logging.getLogger(__name__)

TYPES = {
    "u8": "<B",
    "i8": "<b",
    "u16le": "<H",
    "i16le": "<h",
    "u16be": ">H",
    "i16be": ">h",
    "u32le": "<I",
    "i32le": "<i",
    "u32be": ">I",
    "i32be": ">i",
    "f32le": "<f",
    "f32be": ">f",
}
AXES = {"twist": 0, "abduction": 1, "flexion": 2}


@dataclass(frozen=True)
class HidValue:
    name: str
    offset: int
    type: str
    scale: float = 1.0
    bias: float = 0.0
    min: float | None = None
    max: float | None = None

    @property
    def size(self) -> int:
        return struct.calcsize(TYPES[self.type])


@dataclass(frozen=True)
class HidDrive:
    value: str
    kind: str  # "curl", "splay" or "joint"
    finger: str | None = None
    joint: int | None = None  # MANO joint index 1…15
    axis: int = 2
    gain: float = 1.0
    offset: float = 0.0


@dataclass
class HidLayout:
    name: str
    report_length: int
    values: list[HidValue]
    drives: list[HidDrive]
    report_id: int | None = None
    side: str = "right"
    coupling: FingerCoupling = field(default_factory=FingerCoupling)


def _need(d: dict, key: str, where: str):
    if not isinstance(d, dict):
        raise FileFormatError(f"{where}: expected a mapping, got {short_repr(d)}")
    if key not in d:
        raise FileFormatError(f"{where}: missing field {key!r}")
    return d[key]


def _list(v: Any, where: str) -> list:
    if not isinstance(v, list):
        raise FileFormatError(f"{where}: expected a list, got {short_repr(v)}")
    return v


def _str(v: Any, where: str) -> str:
    if not isinstance(v, str):
        raise FileFormatError(f"{where}: expected a string, got {short_repr(v)}")
    return v


def _int(v: Any, where: str, lo: int, hi: int) -> int:
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise FileFormatError(f"{where}: expected an integer in [{lo}, {hi}], got {short_repr(v)}")
    return v


def _float(v: Any, where: str) -> float:
    if not finite_number(v):
        raise FileFormatError(f"{where}: expected a finite number, got {short_repr(v)}")
    return float(v)


#: Longest input report a layout may describe (bytes).
MAX_REPORT_LENGTH = 4096


def parse_hid_layout(data: dict, where: str = "HID layout") -> HidLayout:
    """Validate a layout mapping (as loaded from YAML); errors name the field."""
    if not isinstance(data, dict):
        raise FileFormatError(f"{where}: expected a mapping at the top level")
    length = _int(_need(data, "report_length", where), f"{where}: report_length", 1, MAX_REPORT_LENGTH)
    values = []
    for i, v in enumerate(_list(_need(data, "values", where), f"{where}: values")):
        w = f"{where}: values[{i}]"
        t = _str(_need(v, "type", w), f"{w}.type")
        if t not in TYPES:
            raise FileFormatError(f"{w}: type {t!r} is not one of {sorted(TYPES)}")
        opt = {k: None if v.get(k) is None else _float(v[k], f"{w}.{k}") for k in ("min", "max")}
        hv = HidValue(
            _str(_need(v, "name", w), f"{w}.name"),
            _int(_need(v, "offset", w), f"{w}.offset", 0, MAX_REPORT_LENGTH),
            t,
            _float(v.get("scale", 1.0), f"{w}.scale"),
            _float(v.get("bias", 0.0), f"{w}.bias"),
            opt["min"],
            opt["max"],
        )
        if hv.offset + hv.size > length:
            raise FileFormatError(
                f"{w}: offset {hv.offset}: bytes {hv.offset}…{hv.offset + hv.size - 1} lie outside the "
                f"report (report_length {length})"
            )
        values.append(hv)
    names = {v.name for v in values}
    if len(names) != len(values):
        raise FileFormatError(f"{where}: value names must be unique")
    drives = []
    for i, d in enumerate(_list(_need(data, "drives", where), f"{where}: drives")):
        w = f"{where}: drives[{i}]"
        value = _str(_need(d, "value", w), f"{w}.value")
        if value not in names:
            raise FileFormatError(
                f"{w}: value {value!r} is not defined under 'values' (their names: {sorted(names)})"
            )
        if "curl" in d or "splay" in d:
            kind = "curl" if "curl" in d else "splay"
            finger = _str(d[kind], f"{w}.{kind}")
            if finger not in FINGERS:
                raise FileFormatError(f"{w}: {kind} finger {finger!r} is not one of {FINGERS}")
            drives.append(HidDrive(value, kind, finger=finger))
        elif "joint" in d:
            joint = _str(d["joint"], f"{w}.joint")
            if joint not in MANO_JOINT_NAMES[1:]:
                raise FileFormatError(f"{w}: joint {joint!r} is not one of {MANO_JOINT_NAMES[1:]}")
            axis = _str(d.get("axis", "flexion"), f"{w}.axis")
            if axis not in AXES:
                raise FileFormatError(f"{w}: axis {axis!r} is not one of {sorted(AXES)}")
            drives.append(
                HidDrive(
                    value,
                    "joint",
                    joint=MANO_JOINT_NAMES.index(joint),
                    axis=AXES[axis],
                    gain=_float(d.get("gain", 1.0), f"{w}.gain"),
                    offset=_float(d.get("offset", 0.0), f"{w}.offset"),
                )
            )
        else:
            raise FileFormatError(f"{w}: needs one of 'curl', 'splay' or 'joint'")
    coupling = data.get("coupling", {})
    if not isinstance(coupling, dict):
        raise FileFormatError(f"{where}: coupling: expected a mapping, got {short_repr(coupling)}")
    known = {f.name: f.default for f in fields(FingerCoupling)}
    for k, v in coupling.items():
        if k not in known:
            raise FileFormatError(f"{where}: coupling: unknown field {short_repr(k)}; known: {sorted(known)}")
        if isinstance(known[k], str):
            _str(v, f"{where}: coupling.{k}")
        else:
            coupling[k] = _float(v, f"{where}: coupling.{k}")
    try:
        coupling = FingerCoupling(**coupling)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"{where}: coupling: {exc}") from exc
    rid = data.get("report_id")
    side = _str(data.get("side", "right"), f"{where}: side")
    if side not in ("right", "left"):
        raise FileFormatError(f"{where}: side must be 'right' or 'left', got {side!r}")
    return HidLayout(
        _str(data.get("name", "hid-glove"), f"{where}: name"),
        length,
        values,
        drives,
        None if rid is None else _int(rid, f"{where}: report_id", 0, 255),
        side,
        coupling,
    )


def load_hid_layout(path: str | Path) -> HidLayout:
    """Read and validate an HID glove layout YAML file (format: see docs/trackers.md)."""
    return parse_hid_layout(read_yaml(path, "HID glove layout"), str(path))


class ReportError(ValueError):
    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind


def decode_report(report: bytes, layout: HidLayout) -> dict[str, float]:
    """One input report → value name → scaled value. Raises :class:`ReportError`."""
    if len(report) != layout.report_length:
        raise ReportError(
            f"report of {len(report)} bytes, layout expects {layout.report_length}", "malformed"
        )
    if layout.report_id is not None and report[0] != layout.report_id:
        raise ReportError(f"report id {report[0]} != {layout.report_id}", "malformed")
    out = {}
    for v in layout.values:
        (raw,) = struct.unpack_from(TYPES[v.type], report, v.offset)
        if not np.isfinite(raw):
            raise ReportError(f"{v.name} is {raw}", "nonfinite")
        if (v.min is not None and raw < v.min) or (v.max is not None and raw > v.max):
            raise ReportError(f"{v.name}={raw} outside [{v.min}, {v.max}]", "out_of_range")
        value = raw * v.scale + v.bias
        if not np.isfinite(value):  # a huge float times the scale
            raise ReportError(f"{v.name}={raw} scales to {value}", "nonfinite")
        out[v.name] = value
    return out


def report_bytes(data: Any) -> bytes:
    """What a transport's ``read`` returned → bytes; :class:`ReportError` ("malformed") if it is
    not bytes or a sequence of integers 0…255."""
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    try:
        if isinstance(data, str) or not all(isinstance(b, int) for b in data):
            raise TypeError(type(data).__name__)
        return bytes(data)
    except (TypeError, ValueError) as exc:
        kind = type(data).__name__
        raise ReportError(f"read returned {kind} that is not bytes 0…255: {exc}", "malformed") from exc


class HidTransport:
    """The real transport: hidapi's ``hid.device``."""

    def __init__(self, vid: int, pid: int) -> None:
        hid = require("hid", "hardware")
        self._dev = hid.device()
        try:
            self._dev.open(vid, pid)
        except OSError as exc:
            raise DeviceError(
                f"cannot open HID device {vid:04x}:{pid:04x}: {exc}; check that it is plugged in and "
                "that you may access it (udev rule for /dev/hidraw*)"
            ) from exc

    def read(self, size: int, timeout_ms: int) -> list[int]:
        return self._dev.read(size, timeout_ms)

    def close(self) -> None:
        self._dev.close()


class HidGloveTracker(Tracker):
    """HID glove reader.

    Args:
        vid, pid: USB vendor/product id.
        layout: a :class:`HidLayout` or a YAML path.
        transport: an object with ``read(size, timeout_ms)`` and ``close()`` (default hidapi).
        transport_factory: ``factory() -> transport``, called to open and to re-open the glove
            after a failed read (default: hidapi on ``vid:pid``, or keep reading an injected
            ``transport``).
        global_orient, trans: where the FK hand is placed.
        backoff, max_backoff: re-open delays (s) after a failed read.
    """

    source = "hid"

    def __init__(
        self,
        vid: int,
        pid: int,
        layout: HidLayout | str | Path,
        *,
        transport: Any = None,
        transport_factory: Any = None,
        side: str | None = None,
        read_timeout_ms: int = 50,
        global_orient=None,
        trans=None,
        stale_after: float = 0.25,
        backoff: float = 0.1,
        max_backoff: float = 0.5,
    ) -> None:
        self.layout = layout if isinstance(layout, HidLayout) else load_hid_layout(layout)
        side = side or self.layout.side
        super().__init__(side=side, stale_after=stale_after)
        self.vid, self.pid = int(vid), int(pid)
        self.transport = transport
        if transport_factory is None and transport is None:
            transport_factory = self._hidapi
        self.transport_factory = transport_factory
        self.read_timeout_ms = int(read_timeout_ms)
        self.backoff, self.max_backoff = float(backoff), float(max_backoff)
        self.poser = GlovePoser(side, self.layout.coupling, global_orient, trans)

    def _hidapi(self) -> HidTransport:
        return HidTransport(self.vid, self.pid)

    def _open(self) -> None:
        if self.transport is None:
            self.transport = self.transport_factory()
        self._set_connected(True)

    def _close_device(self) -> None:
        transport = self.transport
        if transport is not None and self.transport_factory is not None:
            self.transport = None  # re-opened by the factory
        if transport is not None:
            try:
                transport.close()
            except OSError:
                pass

    def _reopen(self) -> bool:
        """After a failed read: re-open (factory) or wait and retry the injected transport."""
        delay = self.backoff
        while not self._stop.is_set():
            if self._stop.wait(delay):
                return False
            delay = min(2.0 * delay, self.max_backoff)
            if self.transport_factory is None:
                return True  # an injected transport: try reading it again
            try:
                self.transport = self.transport_factory()
            except (OSError, DeviceError) as exc:
                self._error(exc)
                continue
            self._count("reconnects")
            self._set_connected(True)
            return True
        return False

    def _run(self) -> None:
        failed = False
        while not self._stop.is_set():
            try:
                data = self.transport.read(self.layout.report_length, self.read_timeout_ms)
            except (OSError, ValueError, AttributeError) as exc:  # AttributeError: no transport
                if self._stop.is_set():
                    return
                self._count("disconnects")
                self._error(exc)
                self._set_connected(False)
                log.warning("HID glove %04x:%04x read failed: %s; re-opening", self.vid, self.pid, exc)
                failed = True
                if self.transport_factory is not None:
                    self._close_device()
                if not self._reopen():
                    return
                continue
            if failed and self.transport_factory is None:  # the injected transport reads again
                failed = False
                self._count("reconnects")
                self._set_connected(True)
            if data:
                self._handle(self.handle_report, data)

    def values_to_pose(self, values: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """Decoded values → (keypoints [21, 3], pose [16, 3])."""
        curls = np.zeros(5)
        splay = np.zeros(5)
        for d in self.layout.drives:
            if d.kind == "curl":
                curls[FINGERS.index(d.finger)] = values[d.value]
            elif d.kind == "splay":
                splay[FINGERS.index(d.finger)] = values[d.value]
        euler = self.poser.euler(curls, splay)
        for d in self.layout.drives:
            if d.kind == "joint":
                euler[d.joint - 1, d.axis] += d.gain * values[d.value] + d.offset
        lim = self.poser.hand.limits.double().numpy()
        return self.poser.from_euler(np.clip(euler, lim[..., 0], lim[..., 1]))

    def handle_report(self, report: bytes | list[int]) -> None:
        self._count("messages")
        try:
            values = decode_report(report_bytes(report), self.layout)
        except ReportError as exc:
            self._count(exc.kind)
            log.debug("skipping HID report: %s", exc)
            return
        kp, pose = self.values_to_pose(values)
        self._publish(kp, 1.0, self.side, data={"values": values, "pose": pose})
