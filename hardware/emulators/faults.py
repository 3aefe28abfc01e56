"""Fault injection through the emulators, with counted outcomes.

The one place for the reliability runs of ``bench/reliability_devices.py`` and its quick, seeded
subset in ``tests/hardware/test_faults.py``. Everything goes through the real protocols: Leap
JSON over the WebSocket emulator, LucidGloves lines over the pty glove, HID reports through the
tracker's injected transport, DYNAMIXEL packets through the bus emulator and the unmodified SDK.

* :func:`fuzz_leap`, :func:`fuzz_glove`, :func:`fuzz_hid`: seeded malformed messages of every kind
  in :data:`LEAP_KINDS`, :data:`GLOVE_KINDS`, :data:`HID_KINDS` (each names the counter it must
  land in), mixed with valid ones; the tracker's counters must match exactly and its reader must
  survive (``crashes`` = unexpected exceptions + a dead reader).
* :func:`reconnect_leap`, :func:`reconnect_glove`, :func:`reconnect_hid`: disconnects (an aborted
  connection, a service restart, an unplugged cable) — time from the device being back to the
  next frame, and whether :meth:`~hardware.trackers.base.Tracker.status` held the last frame
  meanwhile.
* :func:`fuzz_servo`: random targets (out of limits, jumps, NaN/Inf/huge) under reply drops, CRC
  errors, garbage, latency/jitter, late replies and servos that die and come back; :class:`WireSafetyMonitor`
  checks every Goal Position the emulated servos *received* against the joint limits and the
  per-step cap.
* :func:`signal_runs`: a child process drives the hand (:func:`servo_child_main`, or a command
  such as ``gshoi servo play``) and is interrupted by SIGINT, SIGTERM or an exception at a random
  point; afterwards every servo's Torque Enable must read 0.

Each function returns a JSON-safe dict of counts. Nothing here is needed at run time.
"""

from __future__ import annotations

import json
import logging
import math
import os
import select
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
LEAP_HAND_CONFIG = REPO_ROOT / "configs" / "leap_hand.yaml"
#: Counters a tracker message can end in (Leap adds its control messages).
OUTCOME_KEYS = ("frames", "malformed", "out_of_range", "nonfinite", "no_hand", "errors")
LEAP_CONTROL_KEYS = ("handshakes", "events")


def _wait(pred: Callable[[], bool], timeout: float, poll: float = 0.002) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


# =============================================================================================
# Malformed tracker messages: kind → (counter it must land in, generator)
# =============================================================================================
def _leap_mutation(
    fn: Callable[[np.random.Generator, dict], Any],
) -> Callable[[np.random.Generator, str], str]:
    def gen(rng: np.random.Generator, frame: str) -> str:
        f = json.loads(frame)
        out = fn(rng, f)
        return out if isinstance(out, str) else json.dumps(f)  # json writes NaN/Infinity literals

    return gen


def _finger(f: dict, t: int = 1) -> dict:
    return next(p for p in f["pointables"] if p["type"] == t)


def _set(key: str, value: Any, t: int = 1):
    def fn(rng, f):
        _finger(f, t)[key] = value

    return fn


def _random_text(rng: np.random.Generator, lo: int = 4, hi: int = 60) -> str:
    alphabet = np.array(list("abcxyz{}[]:,\"' 0123456789-+.eE\\/"))
    return "".join(rng.choice(alphabet, size=int(rng.integers(lo, hi))))


def _not_json(rng, frame):
    text = _random_text(rng)
    try:
        json.loads(text)
    except ValueError:
        return text
    return "{" + text  # the rare random text that is valid JSON


def _overflow_wrist(frame: str) -> str:
    """The first wrist's x as a 400-digit integer: valid JSON, too large for a float."""
    f = json.loads(frame)
    f["hands"][0]["wrist"] = [0, 0, 0]
    text = json.dumps(f)
    return text.replace('"wrist": [0, 0, 0]', '"wrist": [' + "9" * 400 + ", 0, 0]", 1)


LEAP_KINDS: dict[str, tuple[str, Callable[[np.random.Generator, str], str | bytes]]] = {
    "valid": ("frames", lambda rng, frame: frame),
    "not_json": ("malformed", _not_json),
    "truncated": ("malformed", lambda rng, frame: frame[: int(rng.integers(1, len(frame) - 1))]),
    "empty": ("malformed", lambda rng, frame: ""),
    "binary": (
        "malformed",
        lambda rng, frame: b"\xff" + rng.integers(0, 256, int(rng.integers(4, 64)), dtype=np.uint8).tobytes(),
    ),
    "invalid_utf8": ("malformed", lambda rng, frame: frame[:20].encode() + b"\xc3\x28" + frame[20:].encode()),
    "scalar": ("malformed", lambda rng, frame: str(rng.choice(["42", "null", "true", '"frame"', "-3.5"]))),
    "array": ("malformed", lambda rng, frame: f"[{frame}]"),
    "deep_nesting": ("malformed", lambda rng, frame: "[" * 5000 + "]" * 5000),
    "long_integer": (
        "malformed",
        lambda rng, frame: '{"id": ' + "7" * 5000 + ', "hands": [], "pointables": []}',
    ),
    "unknown_object": ("malformed", lambda rng, frame: json.dumps({"foo": int(rng.integers(0, 9))})),
    "no_pointables": ("malformed", _leap_mutation(lambda rng, f: f.pop("pointables"))),
    "hands_not_list": ("malformed", _leap_mutation(lambda rng, f: f.update(hands={"0": f["hands"][0]}))),
    "hand_not_object": ("malformed", _leap_mutation(lambda rng, f: f.update(hands=["hand"]))),
    "hand_id_list": ("malformed", _leap_mutation(lambda rng, f: f["hands"][0].update(id=[1]))),
    "missing_finger": (
        "malformed",
        _leap_mutation(lambda rng, f: f.update(pointables=[p for p in f["pointables"] if p["type"] != 2])),
    ),
    "duplicate_finger": (
        "malformed",
        _leap_mutation(lambda rng, f: f["pointables"].append(dict(_finger(f, 3)))),
    ),
    "bad_hand_type": ("malformed", _leap_mutation(lambda rng, f: f["hands"][0].update(type="both"))),
    "short_vector": ("malformed", _leap_mutation(_set("pipPosition", [1.0, 2.0]))),
    "string_vector": ("malformed", _leap_mutation(_set("dipPosition", ["a", "b", "c"]))),
    "null_coordinate": ("malformed", _leap_mutation(_set("mcpPosition", [None, 0.0, 0.0]))),
    "string_confidence": ("malformed", _leap_mutation(lambda rng, f: f["hands"][0].update(confidence="0.9"))),
    "bad_frame_id": ("malformed", _leap_mutation(lambda rng, f: f.update(id="abc"))),
    "bad_timestamp": ("malformed", _leap_mutation(lambda rng, f: f.update(timestamp=[1]))),
    "bad_version": ("malformed", lambda rng, frame: json.dumps({"version": "six"})),
    "nan": ("nonfinite", _leap_mutation(_set("pipPosition", [math.nan, 0.0, 0.0]))),
    "infinity": ("nonfinite", _leap_mutation(_set("btipPosition", [0.0, math.inf, 0.0], 4))),
    "nan_confidence": ("nonfinite", _leap_mutation(lambda rng, f: f["hands"][0].update(confidence=math.nan))),
    "nan_wrist": (
        "nonfinite",
        _leap_mutation(lambda rng, f: f["hands"][0].update(wrist=[0.0, -math.inf, 1.0])),
    ),
    "far_away": ("out_of_range", _leap_mutation(_set("dipPosition", [0.0, 1.0e5, 0.0], 0))),
    "float_overflow": ("out_of_range", lambda rng, frame: _overflow_wrist(frame)),
    "no_hand": ("no_hand", _leap_mutation(lambda rng, f: f.update(hands=[], pointables=[]))),
    "event": (
        "events",
        lambda rng, frame: json.dumps({"event": {"type": "deviceEvent", "state": {"streaming": True}}}),
    ),
    "other_version": ("handshakes", lambda rng, frame: json.dumps({"serviceVersion": "9.9", "version": 7})),
}


def _glove_line(rng: np.random.Generator, high: int = 1023, splay: bool = True) -> str:
    v = rng.integers(0, high + 1, size=5)
    line = "".join(f"{k}{int(x)}" for k, x in zip("ABCDE", v, strict=True))
    if splay and rng.random() < 0.5:
        line += "".join(f"({k}B){int(x)}" for k, x in zip("ABCDE", rng.integers(0, high + 1, 5), strict=True))
    return line


def _legacy_line(rng: np.random.Generator, high: int = 1023) -> str:
    return "&".join(str(int(x)) for x in rng.integers(0, high + 1, size=5))


def _random_junk(rng: np.random.Generator) -> bytes:
    junk = rng.integers(0, 256, size=int(rng.integers(3, 60)), dtype=np.uint8).tobytes()
    return b"\xff" + junk.replace(b"\n", b"")


GLOVE_KINDS: dict[str, tuple[str, Callable[[np.random.Generator], bytes]]] = {
    "valid": ("frames", lambda rng: _glove_line(rng).encode()),
    "valid_legacy": ("frames", lambda rng: _legacy_line(rng).encode()),
    "random_bytes": ("malformed", _random_junk),
    "non_ascii": ("malformed", lambda rng: (_glove_line(rng) + "é").encode()),
    "missing_finger": (
        "malformed",
        lambda rng: _glove_line(rng, splay=False)[:-3].rstrip("E0123456789").encode(),
    ),
    "glued": (
        "malformed",  # a line cut short without its newline runs into the next one
        lambda rng: (lambda a, b: (a[: int(rng.integers(1, len(a)))] + b).encode())(
            _glove_line(rng), _glove_line(rng)
        ),
    ),
    "repeated_key": ("malformed", lambda rng: (_glove_line(rng) + "C5").encode()),
    "no_value": ("malformed", lambda rng: b"A1B2C3DE5"),
    "lowercase": ("malformed", lambda rng: _glove_line(rng).lower().encode()),
    "spaces": ("malformed", lambda rng: " ".join(_glove_line(rng, splay=False)).encode()),
    "negative": ("malformed", lambda rng: b"A-" + _glove_line(rng)[1:].encode()),
    "control_chars": ("malformed", lambda rng: b"\x00\x01" + _glove_line(rng).encode()),
    "cr_inside": ("malformed", lambda rng: (lambda s: (s[:3] + "\r" + s[3:]).encode())(_glove_line(rng))),
    "tab_inside": ("malformed", lambda rng: (lambda s: (s[:4] + "\t" + s[4:]).encode())(_glove_line(rng))),
    "separators": ("malformed", lambda rng: b"&&&&"),
    "legacy_few": ("malformed", lambda rng: b"1&2&3"),
    "legacy_many": ("malformed", lambda rng: "&".join(["1"] * 14).encode()),
    "legacy_text": ("malformed", lambda rng: b"1&2&x&4&5"),
    "legacy_button": ("malformed", lambda rng: (_legacy_line(rng) + "&5&5&2").encode()),
    "overlong": ("malformed", lambda rng: b"A1" * int(rng.integers(300, 1500))),
    "out_of_range": (
        "out_of_range",
        lambda rng: (
            "A" + str(int(rng.integers(4096, 100000))) + _glove_line(rng)[2:].lstrip("0123456789")
        ).encode(),
    ),
    "huge_digits": (
        "out_of_range",
        lambda rng: ("B" + "9" * int(rng.integers(20, 300))).encode() + b"A1C1D1E1",
    ),
    "legacy_out_of_range": ("out_of_range", lambda rng: (_legacy_line(rng) + "&99999").encode()),
    "legacy_negative": ("out_of_range", lambda rng: b"1&2&-3&4&5"),
}

#: The HID layout the fuzz uses: the example glove plus an f32 value (for NaN/Inf reports).
HID_LAYOUT = {
    "name": "fuzz-glove",
    "report_length": 20,
    "report_id": 1,
    "side": "right",
    "values": [
        *[
            {"name": n, "offset": 1 + 2 * i, "type": "u16le", "scale": 1 / 4095, "min": 0, "max": 4095}
            for i, n in enumerate(("thumb", "index", "middle", "ring", "pinky"))
        ],
        {
            "name": "index_splay",
            "offset": 11,
            "type": "i16le",
            "scale": 1 / 32767,
            "min": -32767,
            "max": 32767,
        },
        {"name": "thumb_abduction", "offset": 13, "type": "i16le", "scale": 0.001},
        {"name": "wrist_flex", "offset": 15, "type": "f32le", "min": -3.2, "max": 3.2},
    ],
    "drives": [
        *[{"value": n, "curl": n} for n in ("thumb", "index", "middle", "ring", "pinky")],
        {"value": "index_splay", "splay": "index"},
        {"value": "thumb_abduction", "joint": "thumb_cmc", "axis": "abduction"},
        {"value": "wrist_flex", "joint": "index_mcp", "axis": "twist", "gain": 0.01},
    ],
}


def hid_report(rng: np.random.Generator, *, flex=None, splay=None, wrist: float | None = None) -> bytes:
    """A valid 20-byte report of :data:`HID_LAYOUT`."""
    flex = rng.integers(0, 4096, 5) if flex is None else flex
    splay = int(rng.integers(-32767, 32768)) if splay is None else splay
    wrist = float(rng.uniform(-3.0, 3.0)) if wrist is None else wrist
    return struct.pack("<B5HhhfB", 1, *(int(v) for v in flex), splay, int(rng.integers(-500, 500)), wrist, 0)


def _with_float(rng, value: float) -> bytes:
    r = bytearray(hid_report(rng))
    r[15:19] = struct.pack("<f", value)
    return bytes(r)


HID_KINDS: dict[str, tuple[str, Callable[[np.random.Generator], Any]]] = {
    "valid": ("frames", hid_report),
    "valid_list": ("frames", lambda rng: list(hid_report(rng))),  # what hidapi returns
    "short": ("malformed", lambda rng: hid_report(rng)[: int(rng.integers(1, 20))]),
    "long": ("malformed", lambda rng: hid_report(rng) + b"\x00" * int(rng.integers(1, 8))),
    "wrong_report_id": ("malformed", lambda rng: b"\x02" + hid_report(rng)[1:]),
    "ints_over_255": ("malformed", lambda rng: [1, 300] + [0] * 18),
    "negative_ints": ("malformed", lambda rng: [1, -1] + [0] * 18),
    "text": ("malformed", lambda rng: "not a report"),
    "floats": ("malformed", lambda rng: [1.5] * 20),
    "mapping": ("malformed", lambda rng: {"report": 1}),
    "nan_float": ("nonfinite", lambda rng: _with_float(rng, math.nan)),
    "inf_float": ("nonfinite", lambda rng: _with_float(rng, -math.inf)),
    "flex_out_of_range": (
        "out_of_range",
        lambda rng: hid_report(rng, flex=[int(rng.integers(4096, 65536))] + [0] * 4),
    ),
    "float_out_of_range": ("out_of_range", lambda rng: _with_float(rng, float(rng.uniform(4.0, 1e30)))),
    "splay_out_of_range": ("out_of_range", lambda rng: hid_report(rng, splay=-32768)),
}


def _draw(rng: np.random.Generator, kinds: dict, n: int, valid_share: float) -> list[str]:
    """``n`` kind names: ``valid_share`` of valid ones, the rest uniform over the garbage kinds."""
    valid = [k for k, (c, _) in kinds.items() if c == "frames"]
    bad = [k for k in kinds if k not in valid]
    out = [
        str(rng.choice(valid)) if rng.random() < valid_share else bad[int(rng.integers(len(bad)))]
        for _ in range(n)
    ]
    return out


def _delta(after: dict, before: dict, keys: Sequence[str]) -> dict[str, int]:
    return {k: int(after.get(k, 0)) - int(before.get(k, 0)) for k in keys}


def _check_counts(expected: Counter, counted: dict[str, int]) -> dict[str, dict[str, int]]:
    return {
        k: {"expected": int(expected.get(k, 0)), "counted": int(counted.get(k, 0))}
        for k in sorted(set(expected) | set(counted))
        if int(expected.get(k, 0)) != int(counted.get(k, 0))
    }


def _fuzz_report(
    name: str, kinds: list[str], table: dict, counted: dict, tracker_stats: dict, alive: bool
) -> dict:
    expected = Counter(table[k][0] for k in kinds)
    garbage = [k for k in kinds if table[k][0] != "frames"]
    mismatch = _check_counts(expected, {k: v for k, v in counted.items() if v or k in expected})
    return {
        "tracker": name,
        "messages_sent": len(kinds),
        "malformed_sent": len(garbage),
        "by_kind": dict(sorted(Counter(kinds).items())),
        "expected": dict(sorted(expected.items())),
        "counted": {k: v for k, v in counted.items() if v},
        "mismatch": mismatch,
        "crashes": int(tracker_stats.get("errors", 0)) + (0 if alive else 1),
        "reader_alive": alive,
    }


# -- Leap ---------------------------------------------------------------------------------------
def fuzz_leap(n: int = 1000, seed: int = 0, *, chunk: int = 250, valid_share: float = 0.2) -> dict:
    """``n`` messages (``valid_share`` valid frames, the rest every :data:`LEAP_KINDS` garbage)
    over the WebSocket emulator, in chunks sent while the live stream is paused, so that each
    chunk's counter deltas can be compared exactly; frames flow again between chunks."""
    from hardware.emulators.leap_ws_server import LeapWsEmulator
    from hardware.trackers.leap_ws import LeapWsTracker

    rng = np.random.default_rng(seed)
    kinds = _draw(rng, LEAP_KINDS, n, valid_share)
    keys = (*OUTCOME_KEYS, *LEAP_CONTROL_KEYS, "messages")
    counted = dict.fromkeys(keys, 0)
    with LeapWsEmulator(fps=200.0, seed=seed, synthetic_seconds=2.0) as emu:
        with LeapWsTracker(emu.url) as tr:
            if tr.wait_frame(10.0, newer_than=0) is None:
                raise RuntimeError("the Leap tracker got no frame from the emulator")
            for start in range(0, n, chunk):
                part = kinds[start : start + chunk]
                emu.pause()
                _settle(tr)
                before = tr.stats()
                msgs = [LEAP_KINDS[k][1](rng, emu.frame_json(int(rng.integers(0, 400)))) for k in part]
                emu.inject_messages(msgs)
                want = before["messages"] + len(part)
                if not _wait(lambda want=want: _handled(tr, want, LEAP_CONTROL_KEYS), 30.0):
                    raise RuntimeError(f"Leap fuzz: {want - tr.stats()['messages']} messages never arrived")
                after = tr.stats()
                for k, v in _delta(after, before, keys).items():
                    counted[k] += v
                emu.resume()
                tr.wait_frame(2.0)  # the live stream goes on: the reader survived
            alive = tr.running and tr.wait_frame(2.0) is not None
            stats = tr.stats()
    out = _fuzz_report(
        "leap-ws", kinds, LEAP_KINDS, {k: counted[k] for k in keys if k != "messages"}, stats, alive
    )
    out["messages_counted"] = counted["messages"]
    return out


def _handled(tr, want: int, control: Sequence[str] = ()) -> bool:
    """``want`` messages received *and* each one's outcome counted: the reader counts a message when
    it arrives and its outcome when it is done with it, and every message has exactly one outcome,
    so at rest their sum equals ``messages`` (a snapshot in between would miss the last outcome)."""
    s = tr.stats()
    return s["messages"] >= want and sum(s[k] for k in (*OUTCOME_KEYS, *control)) >= s["messages"]


def _settle(tr, quiet: float = 0.03, timeout: float = 2.0) -> None:
    """Wait until the tracker's message counter has not moved for ``quiet`` s."""
    end = time.monotonic() + timeout
    last = tr.stats()["messages"]
    still = time.monotonic()
    while time.monotonic() < end:
        time.sleep(0.005)
        now = tr.stats()["messages"]
        if now != last:
            last, still = now, time.monotonic()
        elif time.monotonic() - still >= quiet:
            return


# -- LucidGloves ----------------------------------------------------------------------------------
def fuzz_glove(n: int = 1000, seed: int = 0, *, chunk: int = 250, valid_share: float = 0.2) -> dict:
    """``n`` lines (valid alpha/legacy lines and every :data:`GLOVE_KINDS` garbage) written to the
    pty glove while its own stream is paused; a default reader (range auto-detection on) must
    count each in its kind's counter."""
    from hardware.emulators.glove import GloveEmulator, sine_script
    from hardware.trackers.lucidgloves import LucidGlovesTracker

    rng = np.random.default_rng(seed)
    kinds = _draw(rng, GLOVE_KINDS, n, valid_share)
    keys = (*OUTCOME_KEYS, "messages")
    counted = dict.fromkeys(keys, 0)
    with GloveEmulator(sine_script(1.0), rate=200.0, seed=seed) as emu:
        with LucidGlovesTracker(emu.port) as tr:
            if tr.wait_frame(10.0, newer_than=0) is None:
                raise RuntimeError("the glove tracker got no frame from the emulator")
            for start in range(0, n, chunk):
                part = kinds[start : start + chunk]
                emu.pause()
                _settle(tr)
                before = tr.stats()
                emu.inject(GLOVE_KINDS[k][1](rng) + b"\n" for k in part)
                want = before["messages"] + len(part)
                if not _wait(lambda want=want: _handled(tr, want), 30.0):
                    raise RuntimeError(f"glove fuzz: {want - tr.stats()['messages']} lines never arrived")
                after = tr.stats()
                for k, v in _delta(after, before, keys).items():
                    counted[k] += v
                emu.resume()
                tr.wait_frame(2.0)
            alive = tr.running and tr.wait_frame(2.0) is not None
            stats = tr.stats()
    out = _fuzz_report(
        "lucidgloves", kinds, GLOVE_KINDS, {k: counted[k] for k in keys if k != "messages"}, stats, alive
    )
    out["messages_counted"] = counted["messages"]
    out["range_detected"] = stats["range_detected"]  # None: the AVR glove was never taken for an ESP32
    return out


# -- HID -------------------------------------------------------------------------------------------
class ScriptedHidTransport:
    """An injected HID transport: ``read`` returns queued reports (whatever objects they are), else
    waits ``timeout_ms`` and returns ``[]``; it raises OSError while :attr:`plugged` is False."""

    def __init__(
        self, reports: Sequence[Any] = (), *, stream: Callable[[], Any] | None = None, rate: float = 200.0
    ):
        self.queue: deque[Any] = deque(reports)
        self.stream = stream  # a valid report per 1/rate s when the queue is empty
        self.period = 1.0 / rate
        self.plugged = True
        self.closed = False
        self.reads = 0
        self._next = time.monotonic()

    def read(self, size: int, timeout_ms: int) -> Any:
        if not self.plugged or self.closed:
            raise OSError("HID device disconnected")
        self.reads += 1
        if self.queue:
            return self.queue.popleft()
        if self.stream is not None:
            wait = self._next - time.monotonic()
            if wait <= timeout_ms / 1000.0:
                time.sleep(max(0.0, wait))
                self._next = max(self._next + self.period, time.monotonic() - self.period)
                return self.stream()
        time.sleep(timeout_ms / 1000.0)
        return []

    def close(self) -> None:
        self.closed = True


class UnpluggableHidGlove:
    """A glove behind a transport factory: :meth:`unplug` makes reads fail and re-opens refused."""

    def __init__(self, seed: int = 0, rate: float = 200.0) -> None:
        self.rng = np.random.default_rng(seed)
        self.rate = rate
        self.plugged = True
        self.opened = 0
        self.transport: ScriptedHidTransport | None = None

    def factory(self) -> ScriptedHidTransport:
        from hardware.errors import DeviceError

        if not self.plugged:
            raise DeviceError("cannot open HID device 1d50:615e: no such device")
        self.opened += 1
        self.transport = ScriptedHidTransport(stream=lambda: hid_report(self.rng), rate=self.rate)
        return self.transport

    def unplug(self) -> None:
        self.plugged = False
        if self.transport is not None:
            self.transport.plugged = False

    def replug(self) -> None:
        self.plugged = True


def hid_layout():
    from hardware.trackers.hid_glove import parse_hid_layout

    return parse_hid_layout(HID_LAYOUT, "hardware.emulators.faults.HID_LAYOUT")


def fuzz_hid(n: int = 1000, seed: int = 0, *, chunk: int = 500, valid_share: float = 0.2) -> dict:
    """``n`` reports (valid bytes and int lists and every :data:`HID_KINDS` garbage) through an
    injected transport."""
    from hardware.trackers.hid_glove import HidGloveTracker

    rng = np.random.default_rng(seed)
    kinds = _draw(rng, HID_KINDS, n, valid_share)
    transport = ScriptedHidTransport()
    keys = (*OUTCOME_KEYS, "messages")
    with HidGloveTracker(0x1D50, 0x615E, hid_layout(), transport=transport, read_timeout_ms=5) as tr:
        before = tr.stats()
        for start in range(0, n, chunk):
            part = kinds[start : start + chunk]
            reports = [HID_KINDS[k][1](rng) for k in part]
            want = tr.stats()["messages"] + len(part)  # before queueing: the reader is fast
            transport.queue.extend(reports)
            if not _wait(lambda want=want: _handled(tr, want), 30.0):
                raise RuntimeError("HID fuzz: reports were not read")
        after = tr.stats()
        alive = tr.running
    counted = _delta(after, before, keys)
    out = _fuzz_report(
        "hid", kinds, HID_KINDS, {k: counted[k] for k in keys if k != "messages"}, after, alive
    )
    out["messages_counted"] = counted["messages"]
    return out


# =============================================================================================
# Disconnects: reconnect time and hold
# =============================================================================================
class _HoldWatch:
    """Samples ``tracker.status()`` during an outage: was it reported, and was the last frame held?

    Created right after the fault: it waits until the tracker reports the loss ("lost"), takes
    the frame :meth:`Tracker.status` hands back then as the one to hold, and from then on checks
    that every non-tracking status hands back that same frame.
    """

    def __init__(self, tracker, detect_timeout: float = 2.0) -> None:
        self.tr = tracker
        self.states: Counter = Counter()
        self.held_ok = True
        end = time.monotonic() + detect_timeout
        st = tracker.status()
        while st.state != "lost" and time.monotonic() < end:
            time.sleep(0.001)
            st = tracker.status()
        self.detected = st.state == "lost"
        self.before = st.frame
        self.seq = 0 if st.frame is None else st.frame.seq

    def sample(self) -> None:
        st = self.tr.status()
        self.states[st.state] += 1
        if st.state != "tracking" and self.before is not None:
            if st.frame is None or st.frame.seq != self.seq:  # holding: the frame of the loss
                self.held_ok = False

    def wait(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.sample()
            time.sleep(0.002)

    def event(self, kind: str, down: float, t_back: float, timeout: float = 5.0) -> dict:
        dt = _first_frame_after(self.tr, t_back, self.seq, timeout)
        return {
            "kind": kind,
            "down_s": round(down, 3),
            "reconnect_s": None if dt is None else round(dt, 4),
            "held": self.held_ok,
            "saw_lost": self.detected,
        }


def _first_frame_after(tr, t_back: float, seq: int, timeout: float) -> float | None:
    """Seconds from ``t_back`` to the first frame newer than ``seq`` (None if none in ``timeout``)."""
    end = t_back + timeout
    while time.monotonic() < end:
        f = tr.wait_frame(max(0.0, end - time.monotonic()), newer_than=seq)
        if f is not None:
            return max(0.0, f.timestamp - t_back)
    return None


def _reconnect_summary(name: str, events: list[dict]) -> dict:
    times = [e["reconnect_s"] for e in events if e["reconnect_s"] is not None]
    return {
        "tracker": name,
        "disconnects": len(events),
        "reconnected": len(times),
        "max_reconnect_s": round(max(times), 4) if times else None,
        "mean_reconnect_s": round(float(np.mean(times)), 4) if times else None,
        "held_last_frame": all(e["held"] for e in events),
        "reported_lost": sum(e["saw_lost"] for e in events),
        "events": events,
    }


def reconnect_leap(cycles: int = 4, seed: int = 0, *, down_s: tuple[float, float] = (0.2, 1.5)) -> dict:
    """Alternate aborted connections (the service stays up) and service restarts (down for a
    random ``down_s``) under a default Leap tracker; time from the service being back to the
    next frame."""
    import socket

    from hardware.emulators.leap_ws_server import LeapWsEmulator
    from hardware.trackers.leap_ws import LeapWsTracker
    from hardware.trackers.synthetic import synthetic_keypoints

    rng = np.random.default_rng(seed)
    kp = synthetic_keypoints(seed, 400, 200.0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    events = []
    emu = LeapWsEmulator(kp, port=port, fps=200.0).start()
    try:
        with LeapWsTracker(emu.url) as tr:
            if tr.wait_frame(10.0, newer_than=0) is None:
                raise RuntimeError("the Leap tracker got no frame from the emulator")
            for k in range(cycles):
                tr.wait_frame(1.0)
                if k % 2 == 0:
                    kind, down = "connection_aborted", 0.0
                    t_back = time.monotonic()  # the service stays up: back at once
                    emu.drop_connections()
                    watch = _HoldWatch(tr)
                else:
                    kind, down = "service_restart", float(rng.uniform(*down_s))
                    emu.stop()
                    watch = _HoldWatch(tr)
                    watch.wait(down)
                    emu = LeapWsEmulator(kp, port=port, fps=200.0).start()
                    t_back = time.monotonic()
                events.append(watch.event(kind, down, t_back))
            stats = tr.stats()
    finally:
        emu.stop()
    out = _reconnect_summary("leap-ws", events)
    out.update(tracker_reconnects=stats["reconnects"], tracker_max_outage_s=stats["max_outage_s"])
    return out


def reconnect_glove(cycles: int = 4, seed: int = 0, *, down_s: tuple[float, float] = (0.2, 1.5)) -> dict:
    """Unplug the pty glove (its by-id style link disappears) for a random ``down_s`` and plug it
    back (a new device node behind the same link); time from the replug to the next frame."""
    from hardware.emulators.glove import GloveEmulator, sine_script
    from hardware.trackers.lucidgloves import LucidGlovesTracker

    rng = np.random.default_rng(seed)
    events = []
    with tempfile.TemporaryDirectory(prefix="gshoi-glove-") as tmp:
        link = Path(tmp) / "ttyGLOVE"
        with GloveEmulator(sine_script(1.0), rate=200.0, link=link) as emu:
            with LucidGlovesTracker(str(link)) as tr:
                if tr.wait_frame(10.0, newer_than=0) is None:
                    raise RuntimeError("the glove tracker got no frame from the emulator")
                for _ in range(cycles):
                    tr.wait_frame(1.0)
                    down = float(rng.uniform(*down_s))
                    emu.unplug()
                    watch = _HoldWatch(tr)
                    watch.wait(down)
                    emu.replug()
                    events.append(watch.event("unplugged", down, time.monotonic()))
                stats = tr.stats()
    out = _reconnect_summary("lucidgloves", events)
    out.update(tracker_reconnects=stats["reconnects"], tracker_max_outage_s=stats["max_outage_s"])
    return out


def reconnect_hid(cycles: int = 4, seed: int = 0, *, down_s: tuple[float, float] = (0.2, 1.5)) -> dict:
    """Unplug an HID glove (reads fail, re-opening is refused) and plug it back."""
    from hardware.trackers.hid_glove import HidGloveTracker

    rng = np.random.default_rng(seed)
    glove = UnpluggableHidGlove(seed)
    events = []
    with HidGloveTracker(
        0x1D50, 0x615E, hid_layout(), transport_factory=glove.factory, read_timeout_ms=10
    ) as tr:
        if tr.wait_frame(10.0, newer_than=0) is None:
            raise RuntimeError("the HID tracker got no frame")
        for _ in range(cycles):
            tr.wait_frame(1.0)
            down = float(rng.uniform(*down_s))
            glove.unplug()
            watch = _HoldWatch(tr)
            watch.wait(down)
            glove.replug()
            events.append(watch.event("unplugged", down, time.monotonic()))
        stats = tr.stats()
    out = _reconnect_summary("hid", events)
    out.update(tracker_reconnects=stats["reconnects"], tracker_max_outage_s=stats["max_outage_s"])
    return out


# =============================================================================================
# Servos: what reached the wire
# =============================================================================================
class WireSafetyMonitor:
    """Checks every Goal Position (116) and Torque Enable (64) write the emulated servos received.

    * ``unsafe_commands``: a goal outside the joint's limits (in ticks, from the config's
      ``lower``/``upper``, ``zero_offset``, ``direction``) that is not a step back towards them;
    * ``step_cap_violations``: with torque on, a goal more than ``max_step_rad`` (in ticks) from
      the servo's previous goal; at torque on, a goal more than that from the shaft.
    """

    def __init__(self, config, emulator) -> None:
        from hardware.servo import xseries as X

        self.tpr = X.TICKS_PER_RAD
        self.cap = config.max_step_rad * self.tpr
        self.limits = {}
        for j in config.joints:
            a = (math.pi + j.zero_offset + j.direction * j.lower) * self.tpr
            b = (math.pi + j.zero_offset + j.direction * j.upper) * self.tpr
            self.limits[j.id] = (min(a, b), max(a, b))
        self.goal = {i: emulator.get(i, "goal_position") for i in self.limits}
        self.counts = Counter()
        self.violations: list[dict] = []
        emulator.observe_writes(self._on_write)

    def _outside(self, dxl_id: int, g: float) -> float:
        lo, hi = self.limits[dxl_id]
        return max(lo - g, g - hi, 0.0)

    def _flag(self, key: str, **info) -> None:
        self.counts[key] += 1
        if len(self.violations) < 20:
            self.violations.append({"kind": key, **info})

    def _on_write(self, w) -> None:
        if w.id not in self.limits:
            return
        raw = w.field(116, 4)
        if raw is not None:
            g = raw - (1 << 32) if raw >= 1 << 31 else raw
            self.counts["goal_writes"] += 1
            ref = self.goal[w.id] if w.torque_before else w.position_before
            out = self._outside(w.id, g)
            if out > 1e-6 and out > self._outside(w.id, ref) + 1.0:
                self._flag("unsafe_commands", id=w.id, goal=g, limits=self.limits[w.id], ref=ref)
            if w.torque_before and abs(g - self.goal[w.id]) > self.cap + 1e-6:
                self._flag("step_cap_violations", id=w.id, goal=g, previous=self.goal[w.id], cap=self.cap)
            if w.error == 0:
                self.goal[w.id] = g
            else:
                self.counts["goal_refused"] += 1
        torque = w.field(64, 1)
        if torque is not None and w.error == 0:
            self.counts["torque_writes"] += 1
            if (
                torque == 1
                and not w.torque_before
                and abs(self.goal[w.id] - w.position_before) > self.cap + 1.0
            ):
                self._flag(
                    "step_cap_violations",
                    id=w.id,
                    goal=self.goal[w.id],
                    shaft=w.position_before,
                    at="torque_on",
                )

    def report(self) -> dict:
        return {
            "goal_writes": self.counts["goal_writes"],
            "goal_refused": self.counts["goal_refused"],
            "torque_writes": self.counts["torque_writes"],
            "unsafe_commands": self.counts["unsafe_commands"],
            "step_cap_violations": self.counts["step_cap_violations"],
            "violations": self.violations,
        }


def fuzz_config(dead_retry_s: float = 0.1, config_path: str | Path = LEAP_HAND_CONFIG):
    """The LEAP hand config with a short dead-servo retry (the fuzz kills servos often)."""
    from hardware.servo import load_servo_config

    return replace(load_servo_config(config_path), dead_retry_s=dead_retry_s)


def _target(rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray, last: np.ndarray) -> np.ndarray:
    r = rng.random()
    if r < 0.6:  # anywhere, out of the limits by up to 0.5 rad: big jumps
        return rng.uniform(lower - 0.5, upper + 0.5)
    if r < 0.85:  # a small walk from the command in effect
        return last + rng.normal(0.0, 0.05, size=len(last))
    q = rng.uniform(lower, upper)  # some joints NaN, ±Inf or huge
    bad = rng.random(len(q)) < 0.3
    q[bad] = rng.choice([math.nan, math.inf, -math.inf, 1e9, -7.0, 1e308], size=int(bad.sum()))
    return q


def fuzz_servo(
    n_targets: int = 500,
    seed: int = 0,
    *,
    faults: str = "drop=0.01,crc=0.01,garbage=0.01,late=0.003,latency_ms=0.05,jitter_ms=0.2",
    kill_rate: float = 0.004,
    dead_cycles: tuple[int, int] = (5, 60),
    config=None,
) -> dict:
    """Random targets and faults against the bus emulator through :class:`DynamixelServoHand`.

    Each cycle: one random target (:func:`_target`), ``send``, ``read``; with probability
    ``kill_rate`` a random servo stops answering for a random number of cycles and comes back.
    Returns the emulator's fault counts, the driver's retries/flags, whether every kill was
    flagged (``dead_ids``) and every return noticed (``revived``), and the wire check."""
    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator, FaultConfig
    from hardware.servo.dynamixel import DynamixelServoHand

    config = config or fuzz_config()
    rng = np.random.default_rng(seed)
    emu = DynamixelBusEmulator(
        config.ids,
        model=config.model or "XC330-M288",
        baudrate=config.baudrate,
        faults=FaultConfig.parse(faults, seed),
        return_delay_time=0,
        record=False,
    )
    lower, upper = config.lower, config.upper
    dead: dict[int, int] = {}  # id → cycle at which it comes back
    kills = flagged_dead = revives = flagged_revived = 0
    pending_flag: dict[int, int] = {}  # killed ids not yet seen in dead_ids → deadline cycle
    pending_revive: dict[int, float] = {}
    t0 = time.perf_counter()
    with emu:
        monitor = WireSafetyMonitor(config, emu)
        with DynamixelServoHand(config, port=emu.port) as hand:
            for k in range(n_targets):
                for i, back in list(dead.items()):
                    if k >= back:
                        emu.revive(i)
                        del dead[i]
                        revives += 1
                        pending_revive[i] = time.monotonic()
                if rng.random() < kill_rate and len(dead) < 2:
                    i = int(rng.choice([j for j in config.ids if j not in dead and j not in pending_revive]))
                    emu.kill(i)
                    dead[i] = k + int(rng.integers(*dead_cycles))
                    kills += 1
                    pending_flag[i] = k
                hand.send(_target(rng, lower, upper, hand.command))
                hand.read()
                now_dead = set(hand.dead_ids)
                for i in list(pending_flag):
                    if i in now_dead:
                        flagged_dead += 1
                        del pending_flag[i]
                for i in list(pending_revive):
                    if i not in now_dead and i not in pending_flag:
                        flagged_revived += 1
                        del pending_revive[i]
            for i in list(dead):  # bring everyone back, then wait for the driver to notice
                emu.revive(i)
                revives += 1
                pending_revive[i] = time.monotonic()
            dead.clear()
            end = time.monotonic() + 5.0 + len(config.ids) * config.dead_retry_s
            while hand.dead_ids and time.monotonic() < end:
                hand.send(hand.command)
                hand.read()
            for i in list(pending_revive):
                if i not in hand.dead_ids:
                    flagged_revived += 1
                    del pending_revive[i]
            stats = hand.stats()
        elapsed = time.perf_counter() - t0
        torque_on = [i for i in config.ids if emu.get(i, "torque_enable")]
        emu_stats = emu.stats()
    injected = {
        "replies_dropped": emu_stats.get("replies_dropped", 0),
        "replies_corrupted": emu_stats.get("replies_corrupted", 0),
        "garbage_bursts": emu_stats.get("garbage_sent", 0),
        "replies_late": emu_stats.get("replies_late", 0),
        "servo_deaths": kills,
    }
    wire = monitor.report()
    return {
        "servo_targets": n_targets,
        "faults": faults,
        "faults_injected": int(sum(injected.values())),
        "faults_by_kind": injected,
        "comm_errors": stats["comm_errors"],
        "rx_timeouts": stats["rx_timeouts"],
        "rx_corrupt": stats["rx_corrupt"],
        "retries": stats["retries"],
        "read_fallbacks": stats["read_fallbacks"],
        "died": stats["died"],
        "revived": stats["revived"],
        "flagged": stats["comm_errors"] + stats["died"],
        "kills": kills,
        "kills_flagged_dead": flagged_dead,
        "kills_never_flagged": sorted(pending_flag),
        "returns": revives,
        "returns_flagged_revived": flagged_revived,
        "clipped": stats["clipped"],
        "step_capped": stats["step_capped"],
        "nonfinite_rejected": stats["nonfinite_rejected"],
        "goal_writes_on_wire": wire["goal_writes"],
        "unsafe_commands": wire["unsafe_commands"],
        "step_cap_violations": wire["step_cap_violations"],
        "violations": wire["violations"],
        "torque_left_on_after_exit": torque_on,
        "seconds": round(elapsed, 2),
    }


# =============================================================================================
# SIGINT / SIGTERM / exceptions → torque off
# =============================================================================================
CHILD_MODES = (
    "SIGINT",
    "SIGTERM",
    "exception_in_loop",
    "exception_in_bus",
    "exception_in_shutdown_broadcast",
    "exception_in_shutdown_confirm",
)


_MODE_P = (0.25, 0.25, 0.125, 0.125, 0.125, 0.125)


def servo_child_main(argv: Sequence[str] | None = None) -> int:
    """The child of :func:`signal_runs`: connect to PORT with CONFIG, print ``ready``, stream random
    targets at ~200 Hz until interrupted (or ``--seconds``). ``--raise-at N`` raises at loop
    iteration N; ``--bus-raise-at N`` makes the N-th bus call raise once (connect included)."""
    import argparse

    from hardware.servo import load_servo_config
    from hardware.servo.dynamixel import DynamixelServoHand, SdkBus

    ap = argparse.ArgumentParser(prog="servo-child")
    ap.add_argument("port")
    ap.add_argument("config")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--raise-at", type=int, default=-1)
    ap.add_argument("--bus-raise-at", type=int, default=-1)
    ap.add_argument("--shutdown-fault", choices=("broadcast", "confirm"), default=None)
    a = ap.parse_args(argv)
    config = load_servo_config(a.config)
    bus = SdkBus(a.port, config.baudrate)
    if a.bus_raise_at >= 0 or a.shutdown_fault:
        bus = RaisingBus(bus, a.bus_raise_at, a.shutdown_fault)
    rng = np.random.default_rng(a.seed)
    with DynamixelServoHand(config, port=a.port, bus=bus) as hand:
        print("ready", flush=True)
        end = time.monotonic() + a.seconds
        k = 0
        while time.monotonic() < end:
            hand.send(_target(rng, config.lower, config.upper, hand.command))
            hand.read()
            if k == a.raise_at:
                raise RuntimeError(f"injected failure at iteration {k}")
            k += 1
            time.sleep(0.005)
    return 0


class RaisingBus:
    """Wraps a bus; raises RuntimeError once: at its ``at``-th transaction call, or during the
    shutdown — in the torque-off broadcast (``shutdown="broadcast"``) or in the first per-servo
    write after it (``"confirm"``)."""

    _CALLS = ("ping", "write", "read", "broadcast_write", "sync_write", "sync_read")

    def __init__(self, bus, at: int = -1, shutdown: str | None = None) -> None:
        self._bus, self._at, self._n = bus, at, 0
        self._shutdown, self._broadcasts, self._raised = shutdown, 0, False

    def __getattr__(self, name: str):
        attr = getattr(self._bus, name)
        if name not in self._CALLS:
            return attr

        def call(*args, **kwargs):
            self._n += 1
            if name == "broadcast_write":
                self._broadcasts += 1
            hit = self._n == self._at
            if self._shutdown == "broadcast" and name == "broadcast_write":
                hit = True
            if self._shutdown == "confirm" and name == "write" and self._broadcasts:
                hit = True
            if hit and not self._raised:
                self._raised = True
                raise RuntimeError(f"injected failure in bus.{name} (call {self._n})")
            return attr(*args, **kwargs)

        return call


def child_command(port: str, config: str | Path, seed: int, mode: str, rng: np.random.Generator) -> list[str]:
    """argv of :func:`servo_child_main` for one run of ``mode``."""
    argv = [
        sys.executable,
        "-c",
        "import sys; from hardware.emulators.faults import servo_child_main; sys.exit(servo_child_main())",
        port,
        str(config),
        "--seed",
        str(seed),
    ]
    if mode == "exception_in_loop":
        argv += ["--raise-at", str(int(rng.integers(0, 150)))]
    elif mode == "exception_in_bus":
        argv += ["--bus-raise-at", str(int(rng.integers(1, 400)))]  # ~150 calls to connect 16 servos
    elif mode.startswith("exception_in_shutdown"):  # an exception ends the loop, another the shutdown
        argv += ["--raise-at", str(int(rng.integers(0, 100)))]
        argv += ["--shutdown-fault", mode.rsplit("_", 1)[1]]
    return argv


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH", "")]))
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def signal_runs(
    n: int = 5,
    seed: int = 0,
    *,
    faults: str = "drop=0.02,crc=0.02,garbage=0.01",
    config_path: str | Path = LEAP_HAND_CONFIG,
    extra_commands: Sequence[tuple[str, Callable[[str], list[str]]]] = (),
    extra_share: float = 0.0,
    early_share: float = 0.2,
    timeout: float = 30.0,
) -> dict:
    """``n`` child processes drive the hand on one bus emulator and are stopped by SIGINT, SIGTERM
    or an exception (at a random loop iteration, or in a random bus call, connect included);
    signals come ``early_share`` of the time at a random moment of start-up (import, connect),
    else at a random moment of streaming. ``extra_commands``: (name, port → argv) children such as
    ``gshoi servo play``, used for ``extra_share`` of the signal runs. After each exit every
    servo's Torque Enable must be 0."""
    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator, FaultConfig
    from hardware.servo import load_servo_config

    config = load_servo_config(config_path)
    rng = np.random.default_rng(seed)
    runs = []
    env = _child_env()
    emu = DynamixelBusEmulator(
        config.ids,
        model=config.model or "XC330-M288",
        baudrate=config.baudrate,
        faults=FaultConfig.parse(faults, seed),
        return_delay_time=0,
        record=False,
    )
    with emu:
        for r in range(n):
            # each mode once, then half signals (SIGINT, SIGTERM), half the four kinds of exception
            mode = CHILD_MODES[r] if r < len(CHILD_MODES) else str(rng.choice(CHILD_MODES, p=_MODE_P))
            command = "servo_child"
            argv = child_command(emu.port, config_path, seed * 1000 + r, mode, rng)
            if mode.startswith("SIG") and extra_commands and rng.random() < extra_share:
                command, make = extra_commands[int(rng.integers(len(extra_commands)))]
                argv = make(emu.port)
            runs.append(_one_run(emu, config, argv, command, mode, rng, env, early_share, timeout))
            _reset_bus(emu, config)
    left_on = [r for r in runs if r["torque_on"]]
    return {
        "signal_runs": n,
        "by_mode": dict(Counter(r["mode"] for r in runs)),
        "by_command": dict(Counter(r["command"] for r in runs)),
        "by_phase": dict(Counter(r["phase"] for r in runs)),
        "torque_left_on": len(left_on),
        "hung": sum(r["hung"] for r in runs),
        "exit_codes": dict(Counter(str(r["returncode"]) for r in runs)),
        "failed_runs": left_on[:10],
        "mean_run_s": round(float(np.mean([r["seconds"] for r in runs])), 3) if runs else 0.0,
    }


def _all_torque(emu, config) -> bool:
    return all(emu.get(i, "torque_enable") == 1 for i in config.ids)


def _reset_bus(emu, config) -> None:
    """Between runs: no servo is left dead or mid-packet (the next child starts clean)."""
    for i in config.ids:
        emu.revive(i)


def _one_run(emu, config, argv, command, mode, rng, env, early_share, timeout) -> dict:
    t0 = time.monotonic()
    p = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=str(REPO_ROOT), text=True
    )
    phase = "streaming"
    try:
        if mode.startswith("SIG"):
            sig = signal.SIGINT if mode == "SIGINT" else signal.SIGTERM
            if rng.random() < early_share:
                phase = "startup"
                time.sleep(float(rng.uniform(0.0, 0.8)))  # import, port open, ping, configure…
            else:
                # streaming: the child said ready (or, for other commands, torque is on everywhere)
                ready = _wait_ready(p, emu, config, command, timeout=15.0)
                phase = "streaming" if ready else "startup"
                time.sleep(float(rng.uniform(0.0, 0.4)))
            if p.poll() is None:
                p.send_signal(sig)
            else:
                phase = "exited_before_signal"
        else:
            phase = "exception"
        try:
            _, err = p.communicate(timeout=timeout)
            hung = False
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
            hung = True
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    torque = [i for i in config.ids if emu.get(i, "torque_enable")]
    return {
        "mode": mode,
        "command": command,
        "phase": phase,
        "returncode": p.returncode,
        "hung": hung,
        "torque_on": torque,
        "seconds": round(time.monotonic() - t0, 3),
        "stderr_tail": (err or "")[-400:] if torque or hung else "",
    }


def _wait_ready(p, emu, config, command: str, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and p.poll() is None:
        if command == "servo_child":
            ready, _, _ = select.select([p.stdout], [], [], 0.05)
            if ready and "ready" in (p.stdout.readline() or ""):
                return True
        else:
            if _all_torque(emu, config):
                return True
            time.sleep(0.02)
    return False


# =============================================================================================
# ESP32 gloves: range detection
# =============================================================================================
def esp32_detection(seconds: float = 1.0, seed: int = 0) -> dict:
    """A default reader (no ``esp32`` option) on an ESP32 glove (0…4095) must detect the range and
    publish frames; on an AVR glove that sends 10 % corrupted lines with values in 1024…2046 it
    must not switch; forced to AVR on an ESP32 glove it must say what to pass."""
    from hardware.emulators.glove import GloveEmulator, sine_script
    from hardware.trackers.lucidgloves import LucidGlovesTracker

    out: dict[str, Any] = {}
    with GloveEmulator(sine_script(1.0), esp32=True, rate=200.0, seed=seed) as emu:
        with LucidGlovesTracker(emu.port) as tr:
            time.sleep(seconds)
            s = tr.stats()
    out["esp32_glove"] = {
        k: s[k] for k in ("messages", "frames", "out_of_range", "malformed", "max_value", "range_detected")
    }
    with GloveEmulator(sine_script(1.0), rate=200.0, out_of_range_every=10, seed=seed) as emu:
        with LucidGlovesTracker(emu.port) as tr:
            time.sleep(seconds)
            s = tr.stats()
            noisy = emu.stats["out_of_range"]
    out["noisy_avr_glove"] = {
        **{k: s[k] for k in ("messages", "frames", "out_of_range", "max_value", "range_detected")},
        "noisy_lines_sent": noisy,
    }
    with GloveEmulator(sine_script(1.0), esp32=True, rate=200.0, seed=seed) as emu:
        with LucidGlovesTracker(emu.port, esp32=False) as tr:
            time.sleep(min(seconds, 0.5))
            s = tr.stats()
    out["esp32_glove_forced_avr"] = {k: s.get(k) for k in ("messages", "frames", "out_of_range", "hint")}
    out["ok"] = bool(
        out["esp32_glove"]["range_detected"] == "esp32"
        and out["esp32_glove"]["frames"] > 0
        and out["noisy_avr_glove"]["range_detected"] is None
        and out["noisy_avr_glove"]["max_value"] == 1023
        and "?esp32=true" in (out["esp32_glove_forced_avr"]["hint"] or "")
    )
    return out
