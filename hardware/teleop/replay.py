"""Stepped-mode inputs: the ticks of a recorded run (or a pose track) for :meth:`TeleopLoop.run_stepped`.

* From a ``.gstl`` recording (:func:`steps_from_recording`): each recorded tick at its recorded
  time, seeing the frame it saw (by sequence number), with the tracker connection state and the
  trigger events of that tick. With the recording's settings and start position, the loop then
  computes the same commands as the recorded run (the replay test checks it to the bit).
* From any :class:`hardware.trackers.replay.ReplayTracker` (:func:`steps_from_tracker`): ticks at
  ``rate_hz`` from the first frame, each seeing the newest frame played by then (a pose track's
  frames at ``i / fps``, a recording's at their recorded times).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from hardware.trackers.base import HandFrame

from .loop import Step
from .record import FLAG_CONNECTED, Recording


def _frame(rec_kp, rec_conf, t, seq, side, source="replay", device_time=None) -> HandFrame:
    return HandFrame(
        timestamp=float(t),
        keypoints=np.asarray(rec_kp, dtype=np.float64),
        confidence=np.asarray(rec_conf, dtype=np.float64),
        side=str(side),
        source=source,
        seq=int(seq),
        device_time=None if device_time is None or not np.isfinite(device_time) else float(device_time),
    )


def recording_frames(rec: Recording) -> list[HandFrame]:
    """Every recorded tracker frame, in file order."""
    return [
        _frame(rec.keypoints[i], rec.confidence[i], rec.frame_time[i], rec.frame_seq[i], rec.frame_side[i],
               device_time=rec.frame_device_time[i])
        for i in range(len(rec.frame_time))
    ]  # fmt: skip


def steps_from_recording(rec: Recording, *, record_frames: bool = True) -> Iterator[Step]:
    """The recorded ticks (module docstring)."""
    frames = recording_frames(rec)
    side = rec.header["side"]
    by_seq = {f.seq: f for f in frames if f.side == side}
    per_tick: dict[int, list[HandFrame]] = {}
    if record_frames:
        for f, k in zip(frames, rec.frame_tick, strict=True):
            per_tick.setdefault(int(k), []).append(f)
    events: dict[int, list[str]] = {}
    for e in rec.events:
        tick = e.get("tick")
        if isinstance(tick, int) and e.get("kind") in ("trigger", "release", "denoise_ready"):
            events.setdefault(tick, []).append(e["kind"])
    ticks = rec.ticks
    for k in range(rec.num_ticks):
        seq = int(ticks["seq"][k])
        yield Step(
            t=float(ticks["t"][k]),
            frame=by_seq.get(seq),
            connected=bool(ticks["flags"][k] & FLAG_CONNECTED),
            new_frames=per_tick.get(k, []),
            events=tuple(events.get(k, ())),
        )


def steps_from_tracker(tracker, rate_hz: float, *, record_frames: bool = True) -> Iterator[Step]:
    """Ticks at ``rate_hz`` over a ReplayTracker's frames (its ``keypoints``, ``confidence``,
    ``times``), each tick seeing the newest frame at or before its time."""
    kp, conf = np.asarray(tracker.keypoints), np.asarray(tracker.confidence)
    times = np.asarray(tracker.times, dtype=np.float64)
    side = tracker.side
    ok = np.isfinite(kp).all((1, 2)) & np.isfinite(conf).all(1)
    frames = [_frame(kp[i], conf[i], times[i], i + 1, side) if ok[i] else None for i in range(len(times))]
    if not len(times):
        return
    period = 1.0 / float(rate_hz)
    t0, t_end = float(times[0]), float(times[-1])
    n = int(np.floor((t_end - t0) / period)) + 1
    j = 0  # next frame to deliver
    newest: HandFrame | None = None
    for k in range(n + 1):
        t = t0 + k * period
        new = []
        while j < len(times) and times[j] <= t + 1e-12:
            if frames[j] is not None:
                newest = frames[j]
                new.append(frames[j])
            j += 1
        yield Step(t=t, frame=newest, connected=True, new_frames=new if record_frames else [])
