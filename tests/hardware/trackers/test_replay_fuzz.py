"""Tracker recordings replayed as a tracker (ReplayTracker): fuzzed recordings, as `gshoi tracker probe`
writes them, give a playable tracker or are refused naming the file and the field."""

from __future__ import annotations

from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import check_replay, recording_samples
from hardware.trackers.replay import ReplayTracker


def test_fuzzed_recordings_replay_or_are_refused_by_name():
    target = fuzz.Target("tracker_replay", ReplayTracker, recording_samples, check_replay)
    fuzz.assert_clean(target, 120, seed=0)


def test_a_recording_replays_its_tracker_keypoints(tmp_path):
    path = tmp_path / "probe.npz"
    path.write_bytes(recording_samples()[0].files["probe.npz"])
    t = ReplayTracker(path)
    check_replay(t)
    assert t.fps == 60.0 and t.confidence.shape == (40, 21)
