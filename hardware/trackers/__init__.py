"""Hand trackers: one interface (:class:`Tracker`, :class:`HandFrame`) over Leap Motion
(legacy WebSocket and LeapC), LucidGloves serial gloves, HID gloves, recordings and a
synthetic source. Pick one with a spec string: :func:`open_tracker`. See docs/trackers.md.
"""

from hardware.trackers.base import HandFrame, Tracker
from hardware.trackers.factory import open_tracker

__all__ = ["HandFrame", "Tracker", "open_tracker"]
