"""LeapC tracking through Ultraleap's Python bindings (module ``leap``).

The bindings (github.com/ultraleap/leapc-python-bindings: packages ``leapc-cffi`` and
``leapc-python-api``) are not on PyPI and need the Ultraleap Gemini tracking service;
without them this tracker raises :class:`~gshoi.errors.MissingDependencyError` saying so
(the ``leap-ws:`` tracker with the UltraleapTrackingWebSocket bridge is the pip-only
alternative).

The bindings run their own poll thread and call a ``leap.Listener``; each tracking event
carries ``hands`` whose ``digits`` (thumb … pinky) have ``metacarpal``, ``proximal``,
``intermediate`` and ``distal`` bones with ``prev_joint``/``next_joint`` vectors in
millimetres in the same Leap frame as the WebSocket protocol, and an ``arm`` bone whose
``next_joint`` is the wrist. The thumb's metacarpal has zero length, exactly as in
:mod:`hardware.trackers.leap_frame`, which does the conversion.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from gshoi.errors import GshoiError, MissingDependencyError
from hardware.errors import DeviceError
from hardware.trackers.base import Tracker
from hardware.trackers.leap_frame import LeapTransform, keypoints_from_leap

log = logging.getLogger(__name__)

INSTALL_HINT = (
    "LeapC tracking needs Ultraleap's Python bindings (module 'leap'), which are not on PyPI: "
    "install the Ultraleap Gemini hand-tracking software, then build and `pip install` "
    "leapc-cffi and leapc-python-api from https://github.com/ultraleap/leapc-python-bindings; "
    "or use the pip-only WebSocket tracker 'leap-ws:ws://127.0.0.1:6437/v6.json' with the "
    "UltraleapTrackingWebSocket bridge"
)
TRACKING_MODES = {"desktop": "Desktop", "hmd": "HMD", "screentop": "ScreenTop"}


def import_leap():
    """The ``leap`` module, or MissingDependencyError naming what to install."""
    try:
        import leap  # type: ignore[import-not-found]
    except ImportError as exc:
        raise MissingDependencyError(INSTALL_HINT) from exc
    return leap


def _xyz(v) -> list[float]:
    return [float(v.x), float(v.y), float(v.z)]


def hand_joints(hand) -> tuple[np.ndarray, np.ndarray]:
    """A bindings ``Hand`` → (fingers [5, 5, 3] carp/mcp/pip/dip/tip, wrist [3]) in Leap mm."""
    fingers = np.empty((5, 5, 3), dtype=np.float64)
    for t, d in enumerate(hand.digits):
        m, p, i, dist = d.metacarpal, d.proximal, d.intermediate, d.distal
        fingers[t] = [
            _xyz(m.prev_joint),
            _xyz(m.next_joint),
            _xyz(p.next_joint),
            _xyz(i.next_joint),
            _xyz(dist.next_joint),
        ]
    return fingers, np.asarray(_xyz(hand.arm.next_joint))


def _side(hand_type) -> str:
    name = str(getattr(hand_type, "name", hand_type)).lower()
    return "left" if "left" in name else "right"


class LeapCTracker(Tracker):
    """Args: tracking_mode ("desktop", "hmd", "screentop"), transform, connect_timeout (s)."""

    source = "leapc"

    def __init__(
        self,
        *,
        side: str = "right",
        tracking_mode: str = "desktop",
        transform: LeapTransform | None = None,
        connect_timeout: float = 10.0,
        stale_after: float = 0.25,
    ) -> None:
        super().__init__(side=side, stale_after=stale_after)
        if tracking_mode not in TRACKING_MODES:
            raise GshoiError(
                f"LeapC tracking mode must be one of {sorted(TRACKING_MODES)}, got {tracking_mode!r}"
            )
        self.tracking_mode = tracking_mode
        self.transform = transform or LeapTransform()
        self.connect_timeout = float(connect_timeout)
        self._leap = import_leap()  # fail at construction, with the install hint
        self._connection = None
        self._last_id: int | None = None
        self._extra = {"malformed_hands": 0, "connection_lost": 0}

    def _extra_stats(self) -> dict[str, Any]:
        return dict(self._extra)

    def _make_listener(self):
        tracker = self

        class _Listener(self._leap.Listener):  # type: ignore[name-defined,misc]
            def on_tracking_event(self, event) -> None:
                try:
                    tracker.handle_event(event)
                except Exception as exc:  # never let a bad event kill the bindings' poll thread
                    tracker._count("errors")
                    tracker._error(exc)

            def on_connection_event(self, event) -> None:
                tracker._set_connected(True)

            def on_connection_lost_event(self, event) -> None:
                tracker._extra["connection_lost"] += 1
                tracker._count("disconnects")
                tracker._set_connected(False)

        return _Listener()

    def _open(self) -> None:
        leap = self._leap
        try:
            self._connection = leap.Connection()
            self._connection.add_listener(self._make_listener())
            self._connection.connect(auto_poll=True, timeout=self.connect_timeout)
        except Exception as exc:  # the bindings raise their own LeapError family
            raise DeviceError(
                f"cannot connect to the Ultraleap tracking service through LeapC: {exc}; "
                "is the service running and a device plugged in?"
            ) from exc
        self._set_connected(True)
        mode = getattr(leap.TrackingMode, TRACKING_MODES[self.tracking_mode], None)
        if mode is not None:
            try:
                self._connection.set_tracking_mode(mode)
            except Exception as exc:
                log.warning("LeapC: could not set tracking mode %s: %s", self.tracking_mode, exc)

    def _run(self) -> None:
        # The bindings' own poll thread delivers events to the listener; just wait here.
        self._stop.wait()

    def _close_device(self) -> None:
        conn, self._connection = self._connection, None
        if conn is not None:
            try:
                conn.disconnect()
            except Exception as exc:
                log.debug("LeapC disconnect: %s", exc)

    def handle_event(self, event) -> None:
        """Convert and publish one tracking event."""
        self._count("messages")
        frame_id = getattr(event, "tracking_frame_id", None)
        if frame_id is not None:
            frame_id = int(frame_id)
            if self._last_id is not None and frame_id > self._last_id + 1:
                self._count("dropped", frame_id - self._last_id - 1)
            self._last_id = frame_id
        hands = list(getattr(event, "hands", []))
        if not hands:
            self._count("no_hand")
            return
        stamp = getattr(event, "timestamp", None)
        device_time = None if stamp is None else float(stamp) * 1e-6
        for hand in hands:
            try:
                fingers, wrist = hand_joints(hand)
                conf = float(getattr(hand, "confidence", 1.0))
                if not (np.isfinite(fingers).all() and np.isfinite(wrist).all() and math.isfinite(conf)):
                    raise ValueError("NaN or Inf in hand")
            except (AttributeError, TypeError, ValueError) as exc:
                self._extra["malformed_hands"] += 1
                self._count("malformed")
                log.debug("skipping LeapC hand: %s", exc)
                continue
            kp = self.transform.to_gshoi(keypoints_from_leap(fingers, wrist))
            self._publish(
                kp,
                min(max(conf, 0.0), 1.0),
                _side(hand.type),
                device_time=device_time,
                data={"frame_id": frame_id, "hand_id": getattr(hand, "id", None)},
            )
