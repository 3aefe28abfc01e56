"""A Leap Motion legacy WebSocket (v6 JSON) server on 127.0.0.1, for tests and dry runs.

It speaks what the Leap service and the UltraleapTrackingWebSocket bridge speak: a client
connects to ``/v6.json`` (other paths are refused), receives the header
``{"serviceVersion": ..., "version": 6}``, may send ``{"background": bool}`` /
``{"focused": bool}`` (frames flow while either is set; background is on for new sessions,
as in the bridge), and then gets one JSON frame per tracking frame at ``fps``.

Frames come from keypoints in gshoi's frame (a PoseTrack, an array, or seeded synthetic
motion), converted to Leap millimetres and bones by the inverse of the client's mapping
(:mod:`hardware.trackers.leap_frame`); the optional second hand is the first one mirrored
through the world x = 0 plane. Faults for tests: garbage messages (every N frames or on
demand), raw messages of the caller's choosing (:meth:`LeapWsEmulator.inject_messages`, sent
in order ahead of the next frame, also while paused), dropped connections (every N frames or on
demand), pause/resume, vanishing hands. A service restart is :meth:`LeapWsEmulator.stop` and a
new emulator on the same port.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import GshoiError, require
from hardware.trackers.leap_frame import LeapTransform, leap_joints_from_keypoints

log = logging.getLogger(__name__)

PATH = "/v6.json"
#: Garbage kinds cycled through by the fault injector.
GARBAGE_KINDS = (
    "not_json",
    "truncated",
    "array",
    "no_pointables",
    "nan",
    "missing_finger",
    "bad_type",
    "binary",
)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-12 else np.array([0.0, 0.0, -1.0])


def _bone_basis(a: np.ndarray, b: np.ndarray, up_hint: np.ndarray) -> list[list[float]]:
    """Leap-style bone basis rows (x lateral, y up, z = −bone direction)."""
    z = -_unit(b - a)
    x = np.cross(up_hint, z)
    x = _unit(x) if np.linalg.norm(x) > 1e-9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(z, x)
    return [x.tolist(), y.tolist(), z.tolist()]


def leap_hand_json(
    kp_gshoi: np.ndarray, side: str, hand_id: int, transform: LeapTransform, *, confidence: float = 1.0
) -> tuple[dict, list[dict]]:
    """One hand [21, 3] (m, gshoi frame) → its v6 ``hands[]`` entry and five ``pointables[]``."""
    kp = transform.to_leap(kp_gshoi)  # [21, 3] mm
    wrist, fingers = leap_joints_from_keypoints(kp)
    mcps = kp[[5, 9, 13, 17]]
    palm = 0.5 * (wrist + mcps.mean(0))
    direction = _unit(kp[9] - wrist)
    across = kp[5] - kp[17]  # pinky → index
    normal = _unit(np.cross(direction, across) if side == "left" else np.cross(across, direction))
    elbow = wrist - 250.0 * direction
    hand = {
        "armBasis": _bone_basis(elbow, wrist, -normal),
        "armWidth": 60.0,
        "confidence": float(confidence),
        "direction": direction.tolist(),
        "elbow": elbow.tolist(),
        "grabAngle": 0.0,
        "grabStrength": 0.0,
        "id": int(hand_id),
        "palmNormal": normal.tolist(),
        "palmPosition": palm.tolist(),
        "palmVelocity": [0.0, 0.0, 0.0],
        "palmWidth": 85.0,
        "pinchDistance": float(np.linalg.norm(kp[4] - kp[8])),
        "pinchStrength": 0.0,
        "timeVisible": 1.0,
        "type": side,
        "wrist": wrist.tolist(),
    }
    pointables = []
    for t in range(5):
        f = fingers[t]
        bases = [_bone_basis(f[j], f[j + 1] if j < 4 else f[j], -normal) for j in range(4)]
        pointables.append(
            {
                "bases": bases,
                "btipPosition": f[4].tolist(),
                "carpPosition": f[0].tolist(),
                "dipPosition": f[3].tolist(),
                "mcpPosition": f[1].tolist(),
                "pipPosition": f[2].tolist(),
                "tipPosition": f[4].tolist(),
                "direction": _unit(f[4] - f[1]).tolist(),
                "extended": True,
                "handId": int(hand_id),
                "id": int(hand_id) * 10 + t,
                "length": float(np.linalg.norm(np.diff(f[1:], axis=0), axis=1).sum()),
                "type": t,
                "width": 18.0,
            }
        )
    return hand, pointables


def leap_frame_json(
    frame_id: int,
    timestamp_us: int,
    hands: list[tuple[np.ndarray, str, int]],
    transform: LeapTransform | None = None,
    frame_rate: float = 110.0,
) -> str:
    """A v6 tracking frame; hands: (keypoints [21, 3] m gshoi, side, hand id) tuples."""
    transform = transform or LeapTransform()
    hand_list, pointables = [], []
    for kp, side, hid in hands:
        h, p = leap_hand_json(kp, side, hid, transform)
        hand_list.append(h)
        pointables.extend(p)
    frame = {
        "currentFrameRate": float(frame_rate),
        "devices": [],
        "id": int(frame_id),
        "timestamp": int(timestamp_us),
        "hands": hand_list,
        "pointables": pointables,
    }
    return json.dumps(frame)


def garbage_message(kind: str, valid_frame: str) -> str | bytes:
    """A broken message of one of :data:`GARBAGE_KINDS`, derived from a valid frame."""
    if kind == "not_json":
        return "this is not JSON {{{"
    if kind == "truncated":
        return valid_frame[: len(valid_frame) // 2]
    if kind == "array":
        return "[1, 2, 3]"
    frame = json.loads(valid_frame)
    if kind == "no_pointables":
        frame.pop("pointables", None)
    elif kind == "nan" and frame["pointables"]:
        frame["pointables"][1]["pipPosition"] = [float("nan"), 0.0, 0.0]  # json writes NaN
    elif kind == "missing_finger" and frame["pointables"]:
        frame["pointables"] = [p for p in frame["pointables"] if p["type"] != 2]
    elif kind == "bad_type" and frame["hands"]:
        frame["hands"][0]["type"] = "both"
    elif kind == "binary":
        return b"\x00\xff\xfe garbage"
    return json.dumps(frame)


def _check_loopback(host: str) -> None:
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = host == "localhost"
    if not ok:
        raise GshoiError(f"the Leap emulator only binds loopback addresses, not {host!r}")


class LeapWsEmulator:
    """The server. Use as a context manager or call :meth:`start` / :meth:`stop`.

    Args:
        source: keypoints [F, 21, 3] (m, gshoi frame), a PoseTrack (``.npz`` path or object;
            ``extras["tracker_keypoints"]`` when present, else ``keypoints``), or None for
            seeded synthetic motion (:class:`hardware.trackers.synthetic.SyntheticMotion`).
        port: TCP port on 127.0.0.1 (0 picks a free one; see :attr:`url`).
        fps: frames per second.
        side: side of the first hand; ``two_hands`` adds the mirrored other hand.
        loop: restart the source at its end (else the hands vanish after the last frame).
        garbage_every, drop_every: inject a garbage message / drop the connection every N frames.
    """

    def __init__(
        self,
        source: np.ndarray | str | Path | Any | None = None,
        *,
        port: int = 0,
        host: str = "127.0.0.1",
        fps: float = 110.0,
        side: str = "right",
        two_hands: bool = False,
        loop: bool = True,
        seed: int = 0,
        synthetic_seconds: float = 10.0,
        garbage_every: int = 0,
        drop_every: int = 0,
        transform: LeapTransform | None = None,
        service_version: str = "gshoi-leap-emulator-1.0",
    ) -> None:
        _check_loopback(host)
        if side not in ("right", "left"):
            raise GshoiError(f"emulated hand side must be 'right' or 'left', got {side!r}")
        if not fps > 0:
            raise GshoiError(f"emulator fps must be positive, got {fps}")
        self.host, self.port = host, int(port)
        self.fps = float(fps)
        self.side = side
        self.two_hands = bool(two_hands)
        self.loop = bool(loop)
        self.garbage_every = int(garbage_every)
        self.drop_every = int(drop_every)
        self.transform = transform or LeapTransform()
        self.service_version = service_version
        self.keypoints = self._load_source(source, seed, synthetic_seconds)
        self.stats: dict[str, Any] = {
            "connections": 0,
            "refused": 0,
            "frames_sent": 0,
            "garbage_sent": 0,
            "drops": 0,
            "raw_sent": 0,
            "client_messages": [],
        }
        self._visible = True
        self._paused = threading.Event()
        self._pending_garbage = 0
        self._raw: deque[str | bytes] = deque()
        self._pending_drop = False
        self._garbage_i = 0
        self._t0 = 0.0
        self._loop_: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop_evt: asyncio.Event | None = None
        self._start_error: BaseException | None = None
        self._conns: set = set()

    # -- source ---------------------------------------------------------------------------
    def _load_source(self, source, seed: int, seconds: float) -> np.ndarray:
        if source is None:
            from hardware.trackers.synthetic import synthetic_keypoints

            n = max(2, round(seconds * self.fps))
            return synthetic_keypoints(seed, n, self.fps, self.side)
        if isinstance(source, (str, Path)):
            from gshoi.data.track import PoseTrack

            source = PoseTrack.load(source)
        if hasattr(source, "keypoints") and hasattr(source, "extras"):
            kp = source.extras.get("tracker_keypoints", source.keypoints)
        else:
            kp = source
        kp = np.asarray(kp, dtype=np.float64)
        if kp.ndim == 2:
            kp = kp[None]
        if kp.ndim != 3 or kp.shape[1:] != (21, 3) or len(kp) == 0:
            raise GshoiError(f"Leap emulator source must be keypoints [F, 21, 3], got {kp.shape}")
        return kp

    def hands_at(self, index: int) -> list[tuple[np.ndarray, str, int]]:
        """The hands of frame ``index`` as (keypoints, side, id)."""
        F = len(self.keypoints)
        if not self._visible or (not self.loop and index >= F):
            return []
        kp = self.keypoints[index % F]
        hands = [(kp, self.side, 1)]
        if self.two_hands:
            mirrored = kp * np.array([-1.0, 1.0, 1.0])
            hands.append((mirrored, "left" if self.side == "right" else "right", 2))
        return hands

    def frame_json(self, index: int) -> str:
        """The JSON of frame ``index`` (frame id index + 1)."""
        return leap_frame_json(
            index + 1, int(index * 1e6 / self.fps), self.hands_at(index), self.transform, self.fps
        )

    # -- controls (thread-safe) ------------------------------------------------------------
    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}{PATH}"

    def inject_garbage(self, n: int = 1) -> None:
        self._pending_garbage += int(n)

    def inject_messages(self, messages: Iterable[str | bytes]) -> int:
        """Queue raw messages (text or binary frames) for the connected client; they go out in
        order before the next tracking frame, even while paused. Returns how many were queued."""
        n = len(self._raw)
        self._raw.extend(messages)
        return len(self._raw) - n

    @property
    def pending_messages(self) -> int:
        """Injected messages not sent yet."""
        return len(self._raw)

    def drop_connections(self) -> None:
        self._pending_drop = True

    def pause(self) -> None:
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    def set_visible(self, visible: bool) -> None:
        """Hide the hands (frames keep coming, with empty ``hands``) or show them again."""
        self._visible = bool(visible)

    # -- server ---------------------------------------------------------------------------
    def start(self, timeout: float = 10.0) -> LeapWsEmulator:
        require("websockets", "hardware")
        self._thread = threading.Thread(target=self._serve_thread, name="leap-emulator", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise GshoiError("the Leap emulator did not start in time")
        if self._start_error is not None:
            raise GshoiError(
                f"the Leap emulator could not listen on {self.host}:{self.port}: {self._start_error}"
            )
        return self

    def stop(self) -> None:
        loop, evt = self._loop_, self._stop_evt
        if loop is not None and evt is not None and not loop.is_closed():
            loop.call_soon_threadsafe(evt.set)
        if self._thread is not None:
            self._thread.join(10.0)

    def __enter__(self) -> LeapWsEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve_thread(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # reported through start()
            self._start_error = exc
            self._ready.set()

    async def _serve(self) -> None:
        from websockets.asyncio.server import serve

        self._loop_ = asyncio.get_running_loop()
        self._stop_evt = asyncio.Event()
        async with serve(self._handler, self.host, self.port, compression=None, max_size=2**20) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._t0 = time.monotonic()
            self._ready.set()
            await self._stop_evt.wait()
            for conn in list(self._conns):
                conn.transport.abort()

    async def _reader(self, conn, flags: dict) -> None:
        async for message in conn:
            try:
                msg = json.loads(message)
            except ValueError:
                continue
            self.stats["client_messages"].append(msg)
            if isinstance(msg, dict):
                for key in ("background", "focused"):
                    if key in msg:
                        flags[key] = bool(msg[key])

    async def _handler(self, conn) -> None:
        if conn.request.path.split("?")[0] != PATH:
            self.stats["refused"] += 1
            await conn.close(1008, "unknown path")
            return
        self.stats["connections"] += 1
        self._conns.add(conn)
        flags = {"background": True, "focused": False}
        reader = asyncio.create_task(self._reader(conn, flags))
        sent_here = 0
        try:
            await conn.send(json.dumps({"serviceVersion": self.service_version, "version": 6}))
            last_index = -1
            while True:
                index = int((time.monotonic() - self._t0) * self.fps)
                if index == last_index:
                    await asyncio.sleep(max(0.0, self._t0 + (index + 1) / self.fps - time.monotonic()))
                    continue
                last_index = index
                while self._raw:
                    await conn.send(self._raw.popleft())
                    self.stats["raw_sent"] += 1
                if self._paused.is_set() or not (flags["background"] or flags["focused"]):
                    continue
                if self._pending_drop or (self.drop_every and sent_here and sent_here % self.drop_every == 0):
                    self._pending_drop = False
                    self.stats["drops"] += 1
                    conn.transport.abort()  # an abrupt loss, as when the service dies
                    return
                frame = self.frame_json(index)
                if self._pending_garbage > 0 or (
                    self.garbage_every and (self.stats["frames_sent"] + 1) % self.garbage_every == 0
                ):
                    self._pending_garbage = max(0, self._pending_garbage - 1)
                    kind = GARBAGE_KINDS[self._garbage_i % len(GARBAGE_KINDS)]
                    self._garbage_i += 1
                    await conn.send(garbage_message(kind, frame))
                    self.stats["garbage_sent"] += 1
                await conn.send(frame)
                self.stats["frames_sent"] += 1
                sent_here += 1
        except Exception as exc:  # the client went away
            log.debug("Leap emulator connection ended: %s", exc)
        finally:
            reader.cancel()
            self._conns.discard(conn)
