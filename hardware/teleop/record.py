"""Teleop recordings (``.gstl``): append-only, crash-safe, and read back exactly.

Layout (docs/formats.md, "Teleop recordings"): the 8-byte magic ``GSHOI-TL``, then chunks

    type (1 byte) | length (uint32 LE) | CRC-32 of type + payload (uint32 LE) | payload

``H`` header (UTF-8 JSON object, always first), ``F`` a raw tracker frame, ``T`` one control
tick (IK pose, denoised pose, target, command), ``E`` an event (JSON: trigger, release, denoise
result, ...), ``Z`` the end (JSON: the run's stats; present only after a clean stop). Binary
payloads are little-endian float64/int64 (:data:`FRAME_FMT`, :func:`tick_layout`).

The :class:`Recorder` packs chunks on the control thread (a few µs) and a writer thread
appends them with one ``os.write`` every ``flush_s`` (≤ 0.1 s), so a ``kill -9`` loses at most
that much and leaves a file whose last chunk may be torn. :func:`read_recording` stops cleanly
at a torn tail (a chunk cut short, or a bad CRC on the file's last chunk) and reports the
bytes it dropped; anything else malformed (a bad magic or header, a corrupt chunk followed by
more data, wrong sizes, NaN/Inf in times or commands) raises :class:`RecordingError`
naming the file and the field.
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import FileFormatError, GshoiError
from gshoi.io import json_default

log = logging.getLogger(__name__)

MAGIC = b"GSHOI-TL"
FORMAT = "gshoi-teleop-log"
VERSION = 1
SUFFIX = ".gstl"
CHUNK_HEAD = struct.Struct("<cII")  # type, payload length, CRC-32 of type + payload
MAX_CHUNK = 1 << 20  # a longer length field is corruption, not a torn tail
#: Frame chunk: timestamp, seq, device_time (NaN: none), side (0 right, 1 left), then
#: keypoints [21, 3] and confidence [21], float64.
FRAME_HEAD = struct.Struct("<dqdB")
FRAME_SIZE = FRAME_HEAD.size + (63 + 21) * 8
#: Tick chunk head: index, t, frame_time (NaN: none), frame seq (0: none), state code, flags,
#: latency_s (NaN: no write this tick); then float64 arrays (see :func:`tick_layout`).
TICK_HEAD = struct.Struct("<qddqBBd")
FLAG_NEW_FRAME = 1  # a new frame of the side arrived this tick
FLAG_CONNECTED = 2  # the tracker's device was connected
FLAG_TRIGGER = 4  # the denoised pose was applied (trigger mode)
SIDE_CODE = {"right": 0, "left": 1}
KINDS = {b"H": "header", b"F": "frame", b"T": "tick", b"E": "event", b"Z": "end"}


class RecordingError(FileFormatError):
    """A teleop recording is malformed; the message names the file and the field."""


def tick_layout(num_joints: int) -> list[tuple[str, tuple[int, ...]]]:
    """The float64 arrays after a tick's head, in order: name and shape."""
    J = int(num_joints)
    return [
        ("ik_pose", (16, 3)),
        ("ik_trans", (3,)),
        ("denoised_pose", (16, 3)),
        ("denoised_trans", (3,)),
        ("target", (J,)),
        ("command", (J,)),
    ]


def tick_size(num_joints: int) -> int:
    return TICK_HEAD.size + 8 * sum(int(np.prod(s)) for _, s in tick_layout(num_joints))


def chunk(kind: bytes, payload: bytes) -> bytes:
    """One chunk: head + payload."""
    return CHUNK_HEAD.pack(kind, len(payload), zlib.crc32(kind + payload)) + payload


def pack_frame(frame) -> bytes:
    """A :class:`hardware.trackers.base.HandFrame` → an ``F`` chunk."""
    dev = math.nan if frame.device_time is None else float(frame.device_time)
    head = FRAME_HEAD.pack(float(frame.timestamp), int(frame.seq), dev, SIDE_CODE.get(frame.side, 255))
    body = np.ascontiguousarray(frame.keypoints, dtype="<f8").tobytes()
    body += np.ascontiguousarray(frame.confidence_array(), dtype="<f8").tobytes()
    return chunk(b"F", head + body)


def pack_tick(
    index: int,
    t: float,
    frame_time: float,
    seq: int,
    state: int,
    flags: int,
    latency_s: float,
    arrays: dict[str, np.ndarray],
    num_joints: int,
) -> bytes:
    head = TICK_HEAD.pack(
        int(index), float(t), float(frame_time), int(seq), int(state), int(flags), float(latency_s)
    )
    parts = [head]
    for name, shape in tick_layout(num_joints):
        a = arrays.get(name)
        a = np.full(shape, np.nan) if a is None else np.asarray(a, dtype="<f8").reshape(shape)
        parts.append(np.ascontiguousarray(a, dtype="<f8").tobytes())
    return chunk(b"T", b"".join(parts))


def pack_json(kind: bytes, obj: dict[str, Any]) -> bytes:
    return chunk(kind, json.dumps(obj, allow_nan=False, default=json_default).encode())


# ============================================================================== writing
class Recorder:
    """Appends chunks to ``path`` from a writer thread (module docstring).

    ``header`` must hold ``joint_names`` and whatever the replay needs (the loop writes its
    settings, the servo limits and the start position). The file must not exist yet: a
    recording is never overwritten. Write errors are logged once and counted; they never stop
    the control loop.
    """

    def __init__(self, path: str | Path, header: dict[str, Any], flush_s: float = 0.05) -> None:
        if not 0 < flush_s <= 0.1:
            raise GshoiError(f"recorder flush interval must be in (0, 0.1] s, got {flush_s}")
        self.path = Path(path)
        self.flush_s = float(flush_s)
        self.num_joints = len(header["joint_names"])
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except FileExistsError as exc:
            raise GshoiError(
                f"--record {self.path}: the file exists; recordings are never overwritten"
            ) from exc
        except OSError as exc:
            raise GshoiError(f"--record {self.path}: cannot create it ({exc.strerror})") from exc
        head = {"format": FORMAT, "version": VERSION, **header}
        self._q: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self.counts = {"chunks": 0, "bytes": 0, "writes": 0, "write_errors": 0}
        self._write(MAGIC + pack_json(b"H", head))
        os.fsync(self._fd)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="teleop-recorder", daemon=True)
        self._thread.start()

    # -- producer side (control thread) --------------------------------------------------------
    def frame(self, frame) -> None:
        self._q.put(pack_frame(frame))

    def tick(self, index, t, frame_time, seq, state, flags, latency_s, **arrays) -> None:
        self._q.put(pack_tick(index, t, frame_time, seq, state, flags, latency_s, arrays, self.num_joints))

    def event(self, kind: str, **info: Any) -> None:
        self._q.put(pack_json(b"E", {"kind": kind, **info}))

    def close(self, end: dict[str, Any] | None = None) -> None:
        """Write the end chunk (a clean stop), flush, fsync and close. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if end is not None:
            try:
                self._q.put(pack_json(b"Z", end))
            except (TypeError, ValueError):
                log.exception("recorder: the end summary is not JSON; closing without it")
        self._q.put(None)
        self._thread.join(5.0)
        try:
            os.fsync(self._fd)
        except OSError:
            pass
        os.close(self._fd)

    # -- writer thread ---------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        try:
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
            self.counts["writes"] += 1
            self.counts["bytes"] += len(data)
        except OSError as exc:
            self.counts["write_errors"] += 1
            if self.counts["write_errors"] == 1:
                log.error("recorder: cannot write %s (%s); the recording is incomplete", self.path, exc)

    def _run(self) -> None:
        buf: list[bytes] = []
        last = time.monotonic()
        done = False
        while not done:
            wait = max(0.0, last + self.flush_s - time.monotonic())
            try:
                item = self._q.get(timeout=wait) if wait > 0 else self._q.get_nowait()
                if item is None:
                    done = True
                else:
                    buf.append(item)
                    self.counts["chunks"] += 1
            except queue.Empty:
                pass
            if buf and (done or time.monotonic() - last >= self.flush_s):
                self._write(b"".join(buf))
                buf.clear()
            if time.monotonic() - last >= self.flush_s:
                last = time.monotonic()


# ============================================================================== reading
@dataclass
class Recording:
    """A recording read back (arrays in file order)."""

    path: Path
    header: dict[str, Any]
    joint_names: tuple[str, ...]
    frame_time: np.ndarray  # [N] s (host monotonic clock of the recording run)
    frame_seq: np.ndarray  # [N] int64
    frame_device_time: np.ndarray  # [N] s, NaN where the device sends none
    frame_side: np.ndarray  # [N] "right"/"left"
    frame_tick: np.ndarray  # [N] int64: ticks recorded before the frame (the tick that read it)
    keypoints: np.ndarray  # [N, 21, 3] m
    confidence: np.ndarray  # [N, 21]
    ticks: dict[str, np.ndarray]  # index, t, frame_time, seq, state, flags, latency_s, then tick_layout
    events: list[dict[str, Any]] = field(default_factory=list)
    end: dict[str, Any] | None = None
    dropped_bytes: int = 0  # bytes of a torn tail that were not read
    torn: bool = False

    @property
    def clean(self) -> bool:
        """True when the run stopped cleanly (the end chunk is there)."""
        return self.end is not None

    @property
    def num_ticks(self) -> int:
        return len(self.ticks["t"])

    def summary(self) -> dict[str, Any]:
        t = self.ticks["t"]
        return {
            "path": str(self.path),
            "frames": len(self.frame_time),
            "ticks": self.num_ticks,
            "seconds": round(float(t[-1] - t[0]), 4) if len(t) > 1 else 0.0,
            "events": len(self.events),
            "clean": self.clean,
            "torn": self.torn,
            "dropped_bytes": self.dropped_bytes,
        }


def is_recording(path: str | Path) -> bool:
    """True when ``path`` starts with the recording magic."""
    try:
        with open(path, "rb") as fh:
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def _header(path: Path, obj: Any) -> tuple[dict, tuple[str, ...]]:
    def bad(key: str, msg: str) -> RecordingError:
        return RecordingError(f"{path}: header.{key}: {msg}")

    if not isinstance(obj, dict):
        raise RecordingError(f"{path}: header: must be a JSON object")
    from gshoi.config import short_repr

    if obj.get("format") != FORMAT:
        raise bad("format", f"expected {FORMAT!r}, got {short_repr(obj.get('format'))}")
    if obj.get("version") != VERSION or isinstance(obj.get("version"), bool):
        raise bad("version", f"this gshoi reads version {VERSION}, got {short_repr(obj.get('version'))}")
    names = obj.get("joint_names")
    if not (isinstance(names, list) and 1 <= len(names) <= 64 and all(isinstance(n, str) for n in names)):
        raise bad("joint_names", "must be a list of 1 to 64 joint names")
    J = len(names)
    if not isinstance(obj.get("side"), str) or obj["side"] not in SIDE_CODE:
        raise bad("side", f"must be 'right' or 'left', got {short_repr(obj.get('side'))}")
    for key in ("start_position", "lower", "upper"):
        v = obj.get(key)
        if not (
            isinstance(v, list)
            and len(v) == J
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v)
        ):
            raise bad(key, f"must be a list of {J} finite numbers")
    ms = obj.get("max_step_rad")
    if isinstance(ms, bool) or not isinstance(ms, int | float) or not (math.isfinite(ms) and ms > 0):
        raise bad("max_step_rad", f"must be a positive number, got {short_repr(ms)}")
    if not isinstance(obj.get("config"), dict):
        raise bad("config", "must be a mapping of teleop settings")
    from .config import TeleopConfig

    try:
        obj["config"] = TeleopConfig.from_dict(obj["config"], f"{path}: header.config").to_dict()
    except GshoiError as exc:
        raise RecordingError(str(exc)) from exc
    return obj, tuple(names)


def _json(path: Path, where: str, payload: bytes) -> Any:
    try:
        return json.loads(payload.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise RecordingError(f"{path}: {where}: not valid UTF-8 JSON ({type(exc).__name__})") from None


def read_recording(path: str | Path) -> Recording:
    """Read a ``.gstl`` recording (module docstring); raises :class:`RecordingError` if malformed."""
    from gshoi.errors import MissingFileError
    from gshoi.limits import cap

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MissingFileError(f"{path}: no such recording") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read it ({exc.strerror})") from None
    if data[: len(MAGIC)] != MAGIC:
        raise RecordingError(f"{path}: magic: not a gshoi teleop recording (it must start with {MAGIC!r})")
    max_frames = int(cap("max_track_frames"))
    pos, n = len(MAGIC), 0
    header: dict | None = None
    names: tuple[str, ...] = ()
    frames: list[bytes] = []
    frame_tick: list[int] = []
    ticks: list[bytes] = []
    events: list[dict] = []
    end = None
    torn = False
    t_size = 0
    while pos < len(data):
        where = f"chunk {n} at byte {pos}"
        if len(data) - pos < CHUNK_HEAD.size:
            torn = True
            break
        kind, length, crc = CHUNK_HEAD.unpack_from(data, pos)
        if length > MAX_CHUNK:
            raise RecordingError(f"{path}: {where}: length {length} is over {MAX_CHUNK} bytes (corrupted)")
        stop = pos + CHUNK_HEAD.size + length
        if stop > len(data):
            torn = True
            break
        payload = data[pos + CHUNK_HEAD.size : stop]
        if zlib.crc32(kind + payload) != crc:
            if stop == len(data):
                torn = True
                break
            raise RecordingError(f"{path}: {where}: CRC mismatch (the file is corrupted, not just cut short)")
        if kind not in KINDS:
            raise RecordingError(f"{path}: {where}: type: unknown chunk type {kind!r}")
        if header is None:
            if kind != b"H":
                raise RecordingError(f"{path}: header: the first chunk must be the header, got {KINDS[kind]}")
            header, names = _header(path, _json(path, "header", payload))
            t_size = tick_size(len(names))
        elif kind == b"H":
            raise RecordingError(f"{path}: {where}: header: a second header")
        elif kind == b"F":
            if length != FRAME_SIZE:
                raise RecordingError(f"{path}: {where}: frame: {length} bytes, expected {FRAME_SIZE}")
            frames.append(payload)
            frame_tick.append(len(ticks))
        elif kind == b"T":
            if length != t_size:
                raise RecordingError(f"{path}: {where}: tick: {length} bytes, expected {t_size}")
            ticks.append(payload)
        elif kind in (b"E", b"Z"):
            obj = _json(path, f"{where}: {KINDS[kind]}", payload)
            if not isinstance(obj, dict):
                raise RecordingError(f"{path}: {where}: {KINDS[kind]}: must be a JSON object")
            if kind == b"E":
                events.append(obj)
            else:
                end = obj
        if len(frames) > max_frames or len(ticks) > max_frames:
            raise RecordingError(f"{path}: frames: more than {max_frames} (GSHOI_MAX_TRACK_FRAMES)")
        pos, n = stop, n + 1
    if header is None:
        raise RecordingError(f"{path}: header: the file ends before the header is complete")
    rec = _arrays(path, header, names, frames, ticks)
    rec.frame_tick = np.asarray(frame_tick, dtype=np.int64)
    rec.events, rec.end, rec.torn = events, end, torn
    rec.dropped_bytes = len(data) - pos
    if torn:
        log.warning("%s: torn tail: %d bytes of an unfinished chunk dropped", path, rec.dropped_bytes)
    return rec


def _arrays(
    path: Path, header: dict, names: tuple[str, ...], frames: list[bytes], ticks: list[bytes]
) -> Recording:
    J = len(names)
    N = len(frames)
    fh = np.zeros(N, dtype=[("t", "<f8"), ("seq", "<i8"), ("dev", "<f8"), ("side", "u1")])
    body = np.zeros((N, 84))
    for i, p in enumerate(frames):
        fh[i] = FRAME_HEAD.unpack_from(p)
        body[i] = np.frombuffer(p, "<f8", 84, FRAME_HEAD.size)
    kp, conf = body[:, :63].reshape(N, 21, 3), body[:, 63:]

    def bad(where: str, i: int, msg: str) -> RecordingError:
        return RecordingError(f"{path}: {where}[{i}]: {msg}")

    for name, ok in (
        ("frames.timestamp", np.isfinite(fh["t"])),
        ("frames.side", fh["side"] <= 1),
        # raw frames may hold NaN/Inf (the loop's gate refused them); finite values must be sane
        ("frames.keypoints", (np.abs(np.where(np.isfinite(kp), kp, 0.0)) < 1e3).all((1, 2))),
        ("frames.confidence", (np.abs(np.where(np.isfinite(conf), conf, 0.5) - 0.5) <= 0.5).all(1)),
        ("frames.seq", fh["seq"] > 0),
    ):
        if not ok.all():
            raise bad(name, int(np.argmin(ok)), "out of range or not finite")
    T = len(ticks)
    th = np.zeros(
        T,
        dtype=[
            ("index", "<i8"),
            ("t", "<f8"),
            ("ft", "<f8"),
            ("seq", "<i8"),
            ("state", "u1"),
            ("flags", "u1"),
            ("lat", "<f8"),
        ],
    )
    layout = tick_layout(J)
    width = sum(int(np.prod(s)) for _, s in layout)
    tb = np.zeros((T, width))
    for i, p in enumerate(ticks):
        th[i] = TICK_HEAD.unpack_from(p)
        tb[i] = np.frombuffer(p, "<f8", width, TICK_HEAD.size)
    from .safety import STATES

    out: dict[str, np.ndarray] = {
        "index": th["index"].copy(),
        "t": th["t"].copy(),
        "frame_time": th["ft"].copy(),
        "seq": th["seq"].copy(),
        "state": th["state"].copy(),
        "flags": th["flags"].copy(),
        "latency_s": th["lat"].copy(),
    }
    k = 0
    for name, shape in layout:
        size = int(np.prod(shape))
        out[name] = tb[:, k : k + size].reshape((T, *shape)).copy()
        k += size
    dt = np.diff(out["t"])
    for name, ok in (
        ("ticks.t", np.isfinite(out["t"])),
        ("ticks.t", np.concatenate([[True], np.nan_to_num(dt, nan=-1.0) > 0])),
        ("ticks.state", out["state"] < len(STATES)),
        ("ticks.seq", out["seq"] >= 0),
        (
            "ticks.command",
            np.isfinite(out["command"]).all(1) & (np.abs(np.nan_to_num(out["command"])) < 100).all(1),
        ),
        ("ticks.frame_time", ~np.isinf(out["frame_time"])),
    ):
        if not ok.all():
            raise bad(name, int(np.argmin(ok)), "out of range, not finite or not increasing")
    return Recording(
        path=path,
        header=header,
        joint_names=names,
        frame_time=fh["t"].copy(),
        frame_seq=fh["seq"].copy(),
        frame_device_time=fh["dev"].copy(),
        frame_side=np.array(["right", "left"])[fh["side"]] if N else np.array([], dtype="<U5"),
        frame_tick=np.zeros(N, dtype=np.int64),
        keypoints=kp,
        confidence=conf,
        ticks=out,
    )
