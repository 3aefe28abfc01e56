"""Trackers from spec strings: which tracker, which device, which options.

Spec strings select a tracker (:func:`open_tracker`)::

    leap-ws:ws://127.0.0.1:6437/v6.json    Leap legacy WebSocket (also the Gemini-era bridge)
    leapc                                  LeapC through Ultraleap's Python bindings
    lucidgloves:/dev/ttyUSB0@115200        LucidGloves over serial
    hid:VID:PID:layout.yaml                HID glove described by a YAML report layout
    replay:FILE.npz                        a recorded PoseTrack
    synthetic:SEED                         seeded synthetic motion + tracker-like noise

Options follow a ``?``: ``lucidgloves:/dev/ttyUSB0@115200?esp32=true&side=left``. Kept apart
from :mod:`hardware.trackers.base` so that the interface never imports a tracker.
"""

from __future__ import annotations

from typing import Any

from gshoi.errors import GshoiError
from hardware.trackers.base import Tracker

TRACKER_KINDS = ("leap-ws", "leapc", "lucidgloves", "hid", "replay", "synthetic")


def _coerce(text: str) -> Any:
    low = text.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_options(query: str) -> dict[str, Any]:
    """``"esp32=true&side=left"`` → ``{"esp32": True, "side": "left"}`` (a bare key is True)."""
    out: dict[str, Any] = {}
    for part in filter(None, query.split("&")):
        key, eq, value = part.partition("=")
        out[key.strip().replace("-", "_")] = _coerce(value.strip()) if eq else True
    return out


def _split_spec(spec: str) -> tuple[str, str, dict[str, Any]]:
    """``"lucidgloves:/dev/ttyUSB0@115200?esp32=true"`` → ``("lucidgloves", "/dev/ttyUSB0@115200",
    {"esp32": True})``: the kind (lower case), the rest before ``?`` and the options."""
    kind, _, rest = spec.strip().partition(":")
    rest, _, query = rest.partition("?")
    return kind.lower(), rest, parse_options(query)


def open_tracker(spec: str, **overrides: Any) -> Tracker:
    """Build (not yet connected) the tracker a spec string names; see the module docstring.

    ``overrides`` are passed to the tracker's constructor and win over ``?key=value`` options.
    Use the result as a context manager: ``with open_tracker(spec) as tr: tr.latest()``.
    """
    kind, rest, options = _split_spec(spec)
    options.update(overrides)
    try:
        tracker = _build(kind, rest, options, spec)
    except TypeError as exc:  # an unknown ?option
        raise GshoiError(f"tracker spec {spec!r}: {exc}") from exc
    tracker.spec = spec
    return tracker


def _build(kind: str, rest: str, options: dict[str, Any], spec: str) -> Tracker:
    """The tracker of one kind; its module is imported here so that each kind's optional
    dependencies (websockets, pyserial, hidapi, LeapC) are needed only when it is used."""
    if kind in ("leap-ws", "leap", "leapws"):
        from hardware.trackers.leap_ws import DEFAULT_URL, LeapWsTracker

        return LeapWsTracker(rest or DEFAULT_URL, **options)
    if kind == "leapc":
        from hardware.trackers.leapc import LeapCTracker

        return LeapCTracker(**options)
    if kind in ("lucidgloves", "glove"):
        from hardware.trackers.lucidgloves import LucidGlovesTracker

        port, at, baud = rest.rpartition("@")
        if not at:
            port, baud = rest, "115200"
        if not port:
            raise GshoiError(
                f"tracker spec {spec!r} names no serial port: use lucidgloves:/dev/ttyUSB0@115200"
            )
        try:
            return LucidGlovesTracker(port, int(baud), **options)
        except ValueError as exc:
            raise GshoiError(f"tracker spec {spec!r}: baud rate {baud!r} is not an integer") from exc
    if kind == "hid":
        from hardware.trackers.hid_glove import HidGloveTracker

        parts = rest.split(":", 2)
        if len(parts) != 3:
            raise GshoiError(f"tracker spec {spec!r}: use hid:VID:PID:layout.yaml (VID/PID in hex)")
        try:
            vid, pid = int(parts[0], 16), int(parts[1], 16)
        except ValueError as exc:
            raise GshoiError(f"tracker spec {spec!r}: VID and PID must be hex numbers such as 1d50") from exc
        return HidGloveTracker(vid, pid, parts[2], **options)
    if kind == "replay":
        from hardware.trackers.replay import ReplayTracker

        if not rest:
            raise GshoiError(f"tracker spec {spec!r} names no file: use replay:TRACK.npz")
        return ReplayTracker(rest, **options)
    if kind == "synthetic":
        from hardware.trackers.synthetic import SyntheticTracker

        try:
            seed = int(rest) if rest else 0
        except ValueError as exc:
            raise GshoiError(f"tracker spec {spec!r}: the seed must be an integer") from exc
        return SyntheticTracker(seed, **options)
    raise GshoiError(f"unknown tracker spec {spec!r}; use one of {', '.join(k + ':' for k in TRACKER_KINDS)}")
