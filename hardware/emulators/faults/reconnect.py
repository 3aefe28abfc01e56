"""Tracker disconnects: the time from the device being back to the next frame, and hold meanwhile."""

from __future__ import annotations

import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from hardware.emulators.faults.messages import UnpluggableHidGlove, hid_layout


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
    with tempfile.TemporaryDirectory(prefix="gshoi-glove-") as tmp:
        link = Path(tmp) / "ttyGLOVE"
        with GloveEmulator(sine_script(1.0), rate=200.0, link=link) as emu:
            with LucidGlovesTracker(str(link)) as tr:
                if tr.wait_frame(10.0, newer_than=0) is None:
                    raise RuntimeError("the glove tracker got no frame from the emulator")
                return _unplug_cycles("lucidgloves", tr, emu, cycles, rng, down_s)


def reconnect_hid(cycles: int = 4, seed: int = 0, *, down_s: tuple[float, float] = (0.2, 1.5)) -> dict:
    """Unplug an HID glove (reads fail, re-opening is refused) and plug it back."""
    from hardware.trackers.hid_glove import HidGloveTracker

    rng = np.random.default_rng(seed)
    glove = UnpluggableHidGlove(seed)
    with HidGloveTracker(
        0x1D50, 0x615E, hid_layout(), transport_factory=glove.factory, read_timeout_ms=10
    ) as tr:
        if tr.wait_frame(10.0, newer_than=0) is None:
            raise RuntimeError("the HID tracker got no frame")
        return _unplug_cycles("hid", tr, glove, cycles, rng, down_s)


def _unplug_cycles(name: str, tr, device, cycles: int, rng, down_s: tuple[float, float]) -> dict:
    """Unplug ``device`` for a random 0.2-1.5 s ``cycles`` times while ``tr`` streams from it;
    the reconnect summary with the tracker's own outage counters."""
    events = []
    for _ in range(cycles):
        tr.wait_frame(1.0)
        down = float(rng.uniform(*down_s))
        device.unplug()
        watch = _HoldWatch(tr)
        watch.wait(down)
        device.replug()
        events.append(watch.event("unplugged", down, time.monotonic()))
    stats = tr.stats()
    out = _reconnect_summary(name, events)
    out.update(tracker_reconnects=stats["reconnects"], tracker_max_outage_s=stats["max_outage_s"])
    return out
