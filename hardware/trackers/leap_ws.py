"""Leap Motion legacy WebSocket client (protocol v6 JSON).

Served by the Leap Motion service (v2–v4) and by Ultraleap's Gemini-era bridge
(UltraleapTrackingWebSocket) at ``ws://127.0.0.1:6437/v6.json``. The protocol:

* on connection the **server** sends a header ``{"version": 6, "serviceVersion": ...}``
  (the bridge sends just ``{"version":6}``); the client checks it;
* the client may send ``{"background": true}`` (frames while not focused) and
  ``{"focused": true}``; the bridge streams only while one of them is set (it sets
  background on new sessions itself);
* then one JSON frame per tracking frame (~110 Hz): ``id``, ``timestamp`` (µs),
  ``currentFrameRate``, ``hands[]`` (``id``, ``type`` "left"/"right", ``confidence``,
  ``palmPosition``, ``wrist``, …) and ``pointables[]`` (``handId``, ``type`` 0 thumb … 4
  pinky, ``carpPosition``, ``mcpPosition``, ``pipPosition``, ``dipPosition``,
  ``btipPosition``, …) in millimetres; ``{"event": ...}`` messages report devices.

Coordinates and the thumb are converted as described in :mod:`hardware.trackers.leap_frame`.
The reader runs its own asyncio loop in a background thread and reconnects with
exponential backoff (0.1 s doubling to 0.5 s by default, so a service that comes back is
streaming again within about half a second); malformed messages and hands are skipped and
counted. Each message ends in one counter: ``handshakes``/``events`` (control messages), a
published frame, ``malformed`` (not JSON, not an object, missing lists or fields, wrong types,
a broken hand), ``nonfinite`` (NaN/Inf coordinates or confidence), ``out_of_range`` (a
coordinate beyond ``max_distance_mm`` or too large for a float) or ``no_hand``. A frame whose
hands are all broken counts under its first broken hand's reason; every broken hand also
counts in ``malformed_hands``.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gshoi.errors import GshoiError, require
from hardware.trackers.base import Tracker
from hardware.trackers.leap_frame import LEAP_JOINT_KEYS, LeapTransform, keypoints_from_leap

log = logging.getLogger(__name__)

DEFAULT_URL = "ws://127.0.0.1:6437/v6.json"
PROTOCOL_VERSION = 6
#: Coordinates farther than this from the device (mm) are not a hand: every Leap tracks < 1.5 m.
MAX_DISTANCE_MM = 3000.0
#: A frame-id jump larger than this is a restart or a corrupt id, not dropped frames.
MAX_ID_GAP = 100_000


def backoff_delays(first: float, cap: float):
    """Reconnect delays: first, 2·first, 4·first, … capped at ``cap`` (an endless generator)."""
    delay = first
    while True:
        yield delay
        delay = min(2.0 * delay, cap)


class LeapParseError(ValueError):
    """A message that is not valid v6 JSON."""


class LeapHandError(ValueError):
    """One hand of a frame cannot be used; ``kind`` is the counter it goes to."""

    def __init__(self, message: str, kind: str = "malformed") -> None:
        super().__init__(message)
        self.kind = kind


@dataclass
class LeapHand:
    """One hand of a frame, converted: keypoints [21, 3] m in gshoi's frame."""

    hand_id: Any
    side: str
    confidence: float
    keypoints: np.ndarray
    wrist_estimated: bool = False


@dataclass
class LeapMessage:
    """A parsed message: kind "header", "event" or "frame"."""

    kind: str
    version: int | None = None
    frame_id: int | None = None
    timestamp_us: float | None = None
    frame_rate: float | None = None
    hands: list[LeapHand] = field(default_factory=list)
    bad_hands: int = 0
    raw: dict[str, Any] | None = None
    bad_kinds: list[str] = field(default_factory=list)  # counter of each broken hand, in order


def _numbers(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """JSON numbers → float array of ``shape``. Null, booleans, strings or the wrong shape are
    malformed (ValueError); an integer too large for a float is ``out_of_range``."""
    arr = np.array(value)  # ragged lists raise ValueError
    if arr.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {arr.shape}")
    if arr.dtype.kind in "iuf":
        return arr.astype(np.float64)
    if arr.dtype.kind == "O" and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in arr.ravel().tolist()
    ):
        try:
            return arr.astype(np.float64)
        except OverflowError as exc:
            raise LeapHandError(f"{what}: number too large for a float", "out_of_range") from exc
    raise ValueError(f"{what}: not all numbers")


def _vec(value: Any) -> np.ndarray:
    return _numbers(value, (3,), "vector")


def _parse_hand(
    hand: dict,
    pointables: dict[Any, dict[int, dict]],
    transform: LeapTransform,
    max_distance_mm: float = MAX_DISTANCE_MM,
) -> LeapHand:
    """One ``hands[]`` entry and its fingers → :class:`LeapHand`. Raises :class:`LeapHandError`
    (``nonfinite``, ``out_of_range``) or KeyError/TypeError/ValueError (malformed)."""
    side = hand["type"]
    if side not in ("left", "right"):
        raise ValueError(f"hand type {side!r}")
    fingers_of_hand = pointables.get(hand["id"], {})
    if sorted(fingers_of_hand) != [0, 1, 2, 3, 4]:
        raise ValueError(f"hand {hand['id']!r} has finger types {sorted(fingers_of_hand)}")
    fingers = np.empty((5, 5, 3), dtype=np.float64)
    for t in range(5):
        p = fingers_of_hand[t]
        tip = p.get("btipPosition", p.get("tipPosition"))
        fingers[t] = _numbers([p[k] for k in LEAP_JOINT_KEYS[:4]] + [tip], (5, 3), f"finger {t}")
    wrist = hand.get("wrist")
    wrist_arr = None if wrist is None else _vec(wrist)
    conf = _numbers(hand.get("confidence", 1.0), (), "confidence").item()
    if not (np.isfinite(fingers).all() and math.isfinite(conf)):
        raise LeapHandError("NaN or Inf in hand", "nonfinite")
    if wrist_arr is not None and not np.isfinite(wrist_arr).all():
        raise LeapHandError("NaN or Inf wrist", "nonfinite")
    far = max(np.abs(fingers).max(), 0.0 if wrist_arr is None else np.abs(wrist_arr).max())
    if far > max_distance_mm:
        raise LeapHandError(f"coordinate {far:.4g} mm is beyond {max_distance_mm:g} mm", "out_of_range")
    kp = transform.to_gshoi(keypoints_from_leap(fingers, wrist_arr))
    if not np.isfinite(kp).all():  # a transform that overflows
        raise LeapHandError("NaN or Inf after the transform", "nonfinite")
    return LeapHand(hand["id"], side, min(max(conf, 0.0), 1.0), kp, wrist_arr is None)


def parse_leap_message(
    text: str | bytes, transform: LeapTransform | None = None, max_distance_mm: float = MAX_DISTANCE_MM
) -> LeapMessage:
    """Parse one v6 message. Raises :class:`LeapParseError` when it is not usable at all;
    a frame whose individual hands are broken comes back with ``bad_hands`` > 0 and the
    counter of each in ``bad_kinds``."""
    transform = transform or LeapTransform()
    try:
        msg = json.loads(text)
    except (ValueError, UnicodeDecodeError, RecursionError) as exc:  # RecursionError: [[[[…]]]]
        raise LeapParseError(f"not JSON: {str(exc)[:200]}") from exc
    except TypeError as exc:  # not str/bytes at all
        raise LeapParseError(f"not a text or binary message: {type(text).__name__}") from exc
    if not isinstance(msg, dict):
        raise LeapParseError(f"expected a JSON object, got {type(msg).__name__}")
    if "event" in msg:
        return LeapMessage("event", raw=msg)
    if "hands" not in msg and "version" in msg:
        try:
            version = int(msg["version"])
        except (TypeError, ValueError, OverflowError) as exc:
            raise LeapParseError(f"bad version {msg['version']!r}") from exc
        return LeapMessage("header", version=version, raw=msg)
    hands, pts = msg.get("hands"), msg.get("pointables")
    if not isinstance(hands, list) or not isinstance(pts, list):
        raise LeapParseError("frame lacks the 'hands' and 'pointables' lists")
    try:
        frame_id = int(msg["id"]) if "id" in msg else None
        stamp = float(msg["timestamp"]) if "timestamp" in msg else None
        rate = float(msg["currentFrameRate"]) if "currentFrameRate" in msg else None
    except (TypeError, ValueError, OverflowError) as exc:
        raise LeapParseError(f"bad frame id/timestamp: {exc}") from exc
    by_hand: dict[Any, dict[int, dict]] = {}
    dup: set = set()
    for p in pts:
        if not isinstance(p, dict) or not isinstance(p.get("handId"), (int, str)):
            continue  # tools and junk pointables belong to no hand
        if not isinstance(p.get("type"), int) or isinstance(p.get("type"), bool):
            continue
        fingers = by_hand.setdefault(p["handId"], {})
        if p["type"] in fingers:
            dup.add(p["handId"])
        fingers[p["type"]] = p
    out = LeapMessage("frame", frame_id=frame_id, timestamp_us=stamp, frame_rate=rate, raw=None)
    for h in hands:
        try:
            if not isinstance(h, dict):
                raise ValueError("hand is not an object")
            if not isinstance(h.get("id"), (int, str)):
                raise ValueError(f"hand id {h.get('id')!r} is not an integer or a string")
            if h["id"] in dup:
                raise ValueError("duplicate finger")
            out.hands.append(_parse_hand(h, by_hand, transform, max_distance_mm))
        except (KeyError, TypeError, ValueError, ArithmeticError) as exc:
            log.debug("skipping Leap hand: %s", exc)
            out.bad_hands += 1
            out.bad_kinds.append(getattr(exc, "kind", "malformed"))
    return out


class LeapWsTracker(Tracker):
    """Leap legacy WebSocket tracker.

    Args:
        url: ``ws://host:port/v6.json``.
        background, focused: send ``{"background": true}`` / ``{"focused": true}`` on connect.
        transform: Leap → gshoi placement (default: the device at the origin, desktop).
        backoff, max_backoff: reconnect delays (s): ``backoff`` doubling up to ``max_backoff``,
            reset after each successful connection. ``max_backoff`` bounds how long a service
            that came back waits for the next attempt.
        open_timeout: WebSocket opening handshake timeout (s).
        max_distance_mm: coordinates farther than this from the device are ``out_of_range``.
        side, stale_after: see :class:`~hardware.trackers.base.Tracker`.
    """

    source = "leap-ws"

    def __init__(
        self,
        url: str = DEFAULT_URL,
        *,
        side: str = "right",
        background: bool = True,
        focused: bool = False,
        transform: LeapTransform | None = None,
        backoff: float = 0.1,
        max_backoff: float = 0.5,
        open_timeout: float = 3.0,
        stale_after: float = 0.25,
        max_distance_mm: float = MAX_DISTANCE_MM,
    ) -> None:
        super().__init__(side=side, stale_after=stale_after)
        if not url.startswith(("ws://", "wss://")):
            raise GshoiError(f"Leap WebSocket URL must start with ws:// or wss://, got {url!r}")
        if not (0 < backoff <= max_backoff):
            raise GshoiError(f"Leap reconnect backoff must satisfy 0 < backoff <= max_backoff, got {backoff}")
        self.url = url
        self.background = bool(background)
        self.focused = bool(focused)
        self.transform = transform or LeapTransform()
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self.open_timeout = float(open_timeout)
        self.max_distance_mm = float(max_distance_mm)
        self.server_version: int | None = None
        self.service_version: str | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self._last_id: int | None = None
        self._ever_connected = False
        self._extra = {
            "handshakes": 0,
            "events": 0,
            "malformed_hands": 0,
            "version_mismatch": 0,
            "id_jumps": 0,
        }

    def _open(self) -> None:
        require("websockets", "hardware")

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except asyncio.CancelledError:
            pass

    def _interrupt(self) -> None:
        loop, task = self._loop, self._task
        if loop is not None and task is not None and not loop.is_closed():
            loop.call_soon_threadsafe(task.cancel)

    def _extra_stats(self) -> dict[str, Any]:
        return {**self._extra, "url": self.url, "server_version": self.server_version}

    async def _main(self) -> None:
        from websockets.asyncio.client import connect
        from websockets.exceptions import WebSocketException

        self._loop = asyncio.get_running_loop()
        self._task = asyncio.current_task()
        watcher = asyncio.create_task(self._watch_stop(self._task))
        try:
            await self._connect_loop(connect, WebSocketException)
        finally:
            watcher.cancel()

    async def _watch_stop(self, task: asyncio.Task) -> None:
        # close() may run before _task exists; polling the stop flag closes that race.
        while not self._stop.is_set():
            await asyncio.sleep(0.05)
        task.cancel()

    async def _connect_loop(self, connect, WebSocketException) -> None:
        delays = backoff_delays(self.backoff, self.max_backoff)
        while not self._stop.is_set():
            try:
                async with connect(
                    self.url,
                    open_timeout=self.open_timeout,
                    proxy=None,
                    compression=None,
                    max_size=2**22,
                    close_timeout=1.0,
                ) as ws:
                    if self._ever_connected:
                        self._count("reconnects")
                    self._ever_connected = True
                    self._set_connected(True)
                    delays = backoff_delays(self.backoff, self.max_backoff)
                    await self._session(ws)
                    self._count("disconnects")  # the server closed cleanly
            except (OSError, WebSocketException, TimeoutError) as exc:
                self._count("disconnects")
                self._error(exc)
                log.info("Leap WebSocket %s: %s; reconnecting", self.url, exc)
            except Exception as exc:  # anything else must not end the reader: count, reconnect
                self._count("disconnects")
                self._count("errors")
                self._error(exc)
                log.exception("Leap WebSocket %s: unexpected error; reconnecting", self.url)
            finally:
                self._set_connected(False)
            if self._stop.is_set():
                break
            await asyncio.sleep(next(delays))

    async def _session(self, ws) -> None:
        if self.background:
            await ws.send(json.dumps({"background": True}))
        if self.focused:
            await ws.send(json.dumps({"focused": True}))
        async for message in ws:
            self._handle(self.handle_message, message)

    def handle_message(self, message: str | bytes) -> None:
        """Count, parse and publish one message (the reader's per-message step)."""
        self._count("messages")
        try:
            msg = parse_leap_message(message, self.transform, self.max_distance_mm)
        except LeapParseError as exc:
            self._count("malformed")
            log.debug("malformed Leap message: %s", exc)
            return
        if msg.kind == "header":
            self._extra["handshakes"] += 1
            changed = msg.version != self.server_version
            self.server_version = msg.version
            self.service_version = str((msg.raw or {}).get("serviceVersion", "")) or None
            if msg.version != PROTOCOL_VERSION:
                self._extra["version_mismatch"] += 1
                if changed:  # once per change, not once per header
                    log.warning("Leap server speaks protocol v%s, this client expects v6", msg.version)
            self._last_id = None
            return
        if msg.kind == "event":
            self._extra["events"] += 1
            return
        if msg.frame_id is not None:
            if self._last_id is not None and msg.frame_id > self._last_id + 1:
                gap = msg.frame_id - self._last_id - 1
                if gap <= MAX_ID_GAP:
                    self._count("dropped", gap)
                else:  # a service restart or a corrupt id: not that many lost frames
                    self._extra["id_jumps"] += 1
            self._last_id = msg.frame_id
        if msg.bad_hands:
            self._extra["malformed_hands"] += msg.bad_hands
        if not msg.hands:
            self._count(msg.bad_kinds[0] if msg.bad_kinds else "no_hand")
            return
        device_time = None if msg.timestamp_us is None else msg.timestamp_us * 1e-6
        for hand in msg.hands:
            self._publish(
                hand.keypoints,
                hand.confidence,
                hand.side,
                device_time=device_time,
                data={
                    "frame_id": msg.frame_id,
                    "hand_id": hand.hand_id,
                    "wrist_estimated": hand.wrist_estimated,
                },
            )
