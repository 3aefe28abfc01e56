"""Malformed tracker messages (Leap JSON, glove lines, HID reports), each kind counted where it must land."""

from __future__ import annotations

import json
import math
import struct
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hardware.emulators.faults.common import LEAP_CONTROL_KEYS, OUTCOME_KEYS, wait_until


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
                if not wait_until(lambda want=want: _handled(tr, want, LEAP_CONTROL_KEYS), 30.0):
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
                if not wait_until(lambda want=want: _handled(tr, want), 30.0):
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
            if not wait_until(lambda want=want: _handled(tr, want), 30.0):
                raise RuntimeError("HID fuzz: reports were not read")
        after = tr.stats()
        alive = tr.running
    counted = _delta(after, before, keys)
    out = _fuzz_report(
        "hid", kinds, HID_KINDS, {k: counted[k] for k in keys if k != "messages"}, after, alive
    )
    out["messages_counted"] = counted["messages"]
    return out
