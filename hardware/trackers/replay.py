"""Replay a recorded PoseTrack (``.npz``) or a teleop recording (``.gstl``) as a tracker.

A pose track plays at its fps (frame i at i / fps); a teleop recording
(:mod:`hardware.teleop.record`, as ``gshoi teleop --record`` writes it) plays its raw tracker
frames of the chosen side (default: the recording's) at their recorded times, and keeps the
whole :class:`~hardware.teleop.record.Recording` in ``recording`` so that ``gshoi teleop`` can
replay its ticks exactly (stepped mode). Either way ``times`` [F] holds the frames' times (s).

The keypoints played are the tracker's own when the recording kept them
(``extras["tracker_keypoints"]``, as ``gshoi tracker probe`` and the teleop recorder
write them), else the track's ``keypoints``; per-keypoint confidence comes from
``extras["confidence"]`` ([F, 21]) when present. Frames with NaN/Inf are skipped and
counted. With ``loop`` the track restarts at its end; without, the tracker stops
publishing and reports ``finished``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import GshoiError
from hardware.trackers.base import Tracker


class ReplayTracker(Tracker):
    """Args: track (path or PoseTrack), loop, speed (× the track's fps), side (default the track's)."""

    source = "replay"

    def __init__(
        self,
        track,
        *,
        loop: bool = False,
        speed: float = 1.0,
        side: str | None = None,
        stale_after: float | None = None,
    ) -> None:
        from gshoi.data.track import PoseTrack

        if not speed > 0:
            raise GshoiError(f"replay speed must be positive, got {speed}")
        self.recording = None
        if isinstance(track, (str, Path)) and _is_recording(track):
            self._init_recording(Path(track), loop=loop, speed=speed, side=side, stale_after=stale_after)
            return
        self.track = PoseTrack.load(track) if isinstance(track, (str, Path)) else track
        fps = float(self.track.fps) * float(speed)
        super().__init__(
            side=side or self.track.side,
            stale_after=stale_after if stale_after is not None else max(0.25, 3.0 / fps),
        )
        kp = self.track.extras.get("tracker_keypoints", self.track.keypoints)
        kp = np.asarray(kp, dtype=np.float64)
        if kp.shape != (len(self.track), 21, 3):
            raise GshoiError(f"replay track keypoints must be [{len(self.track)}, 21, 3], got {kp.shape}")
        conf = self.track.extras.get("confidence")
        conf = np.ones((len(kp), 21)) if conf is None or np.shape(conf) != (len(kp), 21) else np.asarray(conf)
        self.keypoints, self.confidence = kp, conf
        self.times = np.arange(len(kp)) / float(self.track.fps)
        self.speed = float(speed)
        self.loop = bool(loop)
        self.fps = fps
        self.position = 0
        self.loops = 0
        self.finished = False

    def _init_recording(self, path: Path, *, loop, speed, side, stale_after) -> None:
        from hardware.teleop.record import read_recording

        rec = read_recording(path)
        side = side or rec.header["side"]
        mine = rec.frame_side == side
        self.track = None
        self.recording = rec
        self.keypoints = rec.keypoints[mine]
        self.confidence = rec.confidence[mine]
        t = rec.frame_time[mine]
        self.times = t - t[0] if len(t) else t
        dt = np.diff(self.times)
        dt = dt[dt > 0]
        nominal = 1.0 / float(np.median(dt)) if len(dt) else 30.0
        self.fps = nominal * float(speed)
        super().__init__(
            side=side, stale_after=stale_after if stale_after is not None else max(0.25, 3.0 / self.fps)
        )
        self.speed = float(speed)
        self.loop = bool(loop)
        self.position = 0
        self.loops = 0
        self.finished = False

    def _extra_stats(self) -> dict[str, Any]:
        return {
            "position": self.position,
            "length": len(self.keypoints),
            "loops": self.loops,
            "finished": self.finished,
            "nominal_fps": self.fps,
        }

    def _run(self) -> None:
        self._set_connected(True)
        F = len(self.keypoints)
        if F == 0:
            self.finished = True
            return
        span = float(self.times[-1]) + 1.0 / (self.fps / self.speed)  # one loop, in track time
        t0 = time.monotonic()
        n = 0  # frames played since t0 (across loops)
        while not self._stop.is_set():
            i = n % F
            if n and i == 0:
                if not self.loop:
                    self.finished = True
                    return
                self.loops += 1
            wait = t0 + (self.loops * span + float(self.times[i])) / self.speed - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                return
            self._count("messages")
            self._publish(
                self.keypoints[i],
                self.confidence[i],
                self.side,
                device_time=float(self.times[i]),
                data={"frame_index": i},
            )
            n += 1
            self.position = i + 1


def _is_recording(path) -> bool:
    from hardware.teleop.record import is_recording

    return is_recording(path)
