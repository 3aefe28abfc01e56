"""Tracker.status(): track or hold (waiting, tracking, stale, lost), outage timing, and the
per-message guard that keeps a reader alive through a parser bug."""

from __future__ import annotations

import time

import numpy as np

from hardware.trackers.base import Tracker
from hardware.trackers.hid_glove import HidGloveTracker
from hardware.trackers.leap_ws import LeapWsTracker, parse_leap_message


class _Manual(Tracker):
    source = "manual"

    def _run(self) -> None:
        self._stop.wait()


def test_status_goes_waiting_tracking_stale_lost_and_times_the_outage():
    tr = _Manual(stale_after=0.05)
    tr._set_connected(True)
    assert tr.status().state == "waiting" and tr.status().hold and tr.status().frame is None
    tr._publish(np.zeros((21, 3)))
    st = tr.status()
    assert st.state == "tracking" and not st.hold and st.frame.seq == 1
    time.sleep(0.07)
    st = tr.status()
    assert st.state == "stale" and st.hold and st.frame.seq == 1  # the pose to hold
    assert tr.stats()["stale"] >= 1
    tr._set_connected(False)  # the connection went down
    st = tr.status()
    assert st.state == "lost" and st.frame.seq == 1 and tr.stats()["state"] == "lost"
    time.sleep(0.02)
    tr._set_connected(True)
    tr._publish(np.zeros((21, 3)))
    s = tr.stats()
    assert s["state"] == "tracking" and s["outages"] == 1 and 0.02 <= s["last_outage_s"] < 1.0


def test_closing_is_not_an_outage():
    tr = _Manual()
    with tr:
        tr._set_connected(True)
        tr._publish(np.zeros((21, 3)))
    assert tr.stats()["lost_for_s"] is None and tr.stats()["outages"] == 0


def test_a_parser_bug_is_counted_and_the_reader_goes_on(monkeypatch):
    tr = LeapWsTracker()

    def buggy(*a, **k):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr("hardware.trackers.leap_ws.parse_leap_message", buggy)
    tr._handle(tr.handle_message, '{"version": 6}')
    monkeypatch.setattr("hardware.trackers.leap_ws.parse_leap_message", parse_leap_message)
    tr._handle(tr.handle_message, '{"version": 6}')
    s = tr.stats()
    assert s["messages"] == 2 and s["errors"] == 1 and s["handshakes"] == 1
    assert "ZeroDivisionError" in s["last_error"]


def test_hid_reports_that_are_not_bytes_are_malformed():
    from hardware.emulators.faults import hid_layout, hid_report

    tr = HidGloveTracker(1, 2, hid_layout(), transport=object())
    rng = np.random.default_rng(0)
    for report in ([1, 300] + [0] * 18, "text", {"a": 1}, [1.5] * 20, list(hid_report(rng)), hid_report(rng)):
        tr.handle_report(report)
    s = tr.stats()
    assert s["messages"] == 6 and s["malformed"] == 4 and s["frames"] == 2 and s["errors"] == 0
