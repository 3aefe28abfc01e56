"""A live view of a teleop run in rerun (``gshoi teleop --view rerun[:FILE.rrd]``).

:class:`RerunView` is a loop :data:`hardware.teleop.loop.Observer`. On the control thread it only
copies a small tuple (the tick's time, the command, the hand keypoints, the newest tracker
frame's keypoints and the timing) into a bounded queue, at most ``max_hz`` times a second;
when the queue is full the item is dropped and counted, never waited for. A viewer thread
takes the items and logs them to a rerun recording stream, which spawns the viewer
(``--view rerun``) or saves an ``.rrd`` file (``--view rerun:FILE.rrd``):

==============================  =====================================================
entity                          what
==============================  =====================================================
``world/tracker/keypoints``     the newest raw tracker frame (Points3D, finite keypoints)
``world/tracker/bones``         its bones: one line strip per finger, wrist to tip
``world/hand/keypoints|bones``  the loop's hand (IK, after the One Euro filter and the
                                online denoiser): the newest accepted since the last item
``world/object``                the object (Mesh3D, or Points3D of Gaussian centres), static
``robot/command``               the joint commands (Scalars, one series per joint name)
``timing/latency_ms``           frame receipt → observer call (right after the servo write),
                                the largest since the last item
``timing/tick_dt_ms``           the largest gap between ticks since the last item
``timing/dropped``              items dropped so far because the viewer thread was behind
==============================  =====================================================

Times are on the ``time`` timeline (the loop's tick time, s, as a duration). rerun-sdk is the
optional ``viz`` extra (187 MB, not in the lock), imported when a view is made; the rerun API is
injected (``rr=``, :class:`RerunAPI`), so the tests log into a fake of it.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from gshoi.errors import GshoiError, require
from gshoi.hand.topology import FINGER_KEYPOINTS, FINGERS

log = logging.getLogger(__name__)

#: The hand's bones as line strips of keypoint indices (MediaPipe order): wrist → each finger's tip.
BONE_STRIPS: tuple[tuple[int, ...], ...] = tuple((0, *FINGER_KEYPOINTS[f]) for f in FINGERS)
TRACKER_COLOR, HAND_COLOR = (255, 150, 40), (40, 160, 255)


class RerunAPI(Protocol):
    """What :class:`RerunView` uses of the ``rerun`` module (rerun-sdk ≥ 0.23)."""

    RecordingStream: Callable[..., Any]  # .save(path) .spawn() .set_time() .log() .flush() .disconnect()
    Points3D: Callable[..., Any]
    LineStrips3D: Callable[..., Any]
    Scalars: Callable[..., Any]
    SeriesLines: Callable[..., Any]
    Mesh3D: Callable[..., Any]
    Transform3D: Callable[..., Any]


def parse_view_spec(spec: str) -> Path | None:
    """``rerun`` → None (spawn the viewer); ``rerun:FILE.rrd`` → the file to save. Checked before
    the run: a wrong spec, suffix or missing folder is a :class:`GshoiError`."""
    kind, sep, rest = spec.partition(":")
    if kind != "rerun" or (sep and not rest):
        raise GshoiError(f"--view {spec!r}: give rerun (spawn the viewer) or rerun:FILE.rrd (save the view)")
    if not sep:
        return None
    path = Path(rest)
    if path.suffix.lower() != ".rrd":
        raise GshoiError(f"--view {spec}: the saved view's file name must end in .rrd")
    if not path.parent.exists():
        raise GshoiError(f"--view {spec}: folder {path.parent} does not exist")
    return path


def load_rerun() -> RerunAPI:
    """The ``rerun`` module, or an error naming the extra."""
    return require("rerun", "viz")


def bone_strips(kp: np.ndarray) -> list[np.ndarray]:
    """The finite parts of :data:`BONE_STRIPS` as [n, 3] arrays (a NaN keypoint breaks a strip)."""
    ok = np.isfinite(kp).all(1)
    out = []
    for strip in BONE_STRIPS:
        run: list[int] = []
        for i in (*strip, -1):  # -1: the end of the strip
            if i >= 0 and ok[i]:
                run.append(i)
                continue
            if len(run) >= 2:
                out.append(kp[run])
            run = []
    return out


def _nanmax(a: float, b: float) -> float:
    """max(a, b) where NaN means none yet."""
    return b if not a >= b else a


class RerunView:
    """The live view (module docstring); call it as an observer, :meth:`close` at the end.

    Args:
        save: the ``.rrd`` file to write, or None to spawn the viewer.
        joint_names: the command's joint names (the series' names).
        frame_source: returns the newest raw tracker frame (a ``HandFrame`` or None); called on the
            control thread, so it must be cheap (``tracker.latest``). None: no raw frames.
        object_points, object_faces: the object in its own frame (mesh vertices and triangles, or
            points alone), placed by ``object_pose`` [4, 4] in the tracker's frame.
        rr: the rerun API (default: ``import rerun``).
        queue_size: items waiting for the viewer thread; a full queue drops the new item.
        max_hz: items per second of tick time at most (the other ticks only update the timing).
        clock: the clock of the frames' timestamps (the trackers' ``time.monotonic``).
    """

    def __init__(
        self,
        save: str | Path | None,
        joint_names: Sequence[str],
        *,
        frame_source: Callable[[], Any] | None = None,
        object_points: np.ndarray | None = None,
        object_faces: np.ndarray | None = None,
        object_pose: np.ndarray | None = None,
        rr: RerunAPI | None = None,
        queue_size: int = 64,
        max_hz: float = 30.0,
        clock: Callable[[], float] = time.monotonic,
        app_id: str = "gshoi_teleop",
    ) -> None:
        if not (max_hz > 0 and math.isfinite(max_hz)):
            raise GshoiError(f"view rate must be positive, got {max_hz}")
        self.rr = load_rerun() if rr is None else rr
        self.save_path = None if save is None else Path(save)
        self.joint_names = [str(n) for n in joint_names]
        self.frame_source = frame_source
        self.clock = clock
        self.period = 1.0 / float(max_hz)
        self.counts = {"ticks": 0, "offered": 0, "dropped": 0, "logged": 0}
        self.error: str | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=int(queue_size))
        self._next_t: float | None = None
        self._prev_t: float | None = None
        self._seen_seq: int | None = None  # the newest frame seen (latency) and put in an item
        self._sent_seq: int | None = None
        self._hand_kp: np.ndarray | None = None
        self._lat_max = math.nan
        self._dt_max = math.nan
        self._closed = False
        self._stop = threading.Event()
        self.stream = self.rr.RecordingStream(app_id)
        if self.save_path is None:
            self.stream.spawn()
        else:
            self.stream.save(self.save_path)
        self._log_static(object_points, object_faces, object_pose)
        self._thread = threading.Thread(target=self._run, name="teleop-view", daemon=True)
        self._thread.start()

    # -- control thread --------------------------------------------------------------------------
    def __call__(self, t: float, command: np.ndarray, keypoints: np.ndarray | None) -> None:
        """The observer: copy the tick's data into the queue when an item is due; never blocks."""
        c = self.counts
        c["ticks"] += 1
        if self._prev_t is not None:
            self._dt_max = _nanmax(self._dt_max, t - self._prev_t)
        self._prev_t = t
        if keypoints is not None:  # the newest accepted hand since the last item
            self._hand_kp = np.array(keypoints, dtype=np.float64)
        frame = self.frame_source() if self.frame_source is not None else None
        if frame is not None and frame.seq != self._seen_seq:
            self._seen_seq = frame.seq
            if keypoints is not None:  # this tick accepted it: the loop's latency, measured here
                self._lat_max = _nanmax(self._lat_max, self.clock() - frame.timestamp)
        if self._closed or self.error is not None or (self._next_t is not None and t < self._next_t - 1e-9):
            return
        self._next_t = t + self.period if self._next_t is None else max(self._next_t + self.period, t)
        raw = None
        if frame is not None and frame.seq != self._sent_seq:
            self._sent_seq = frame.seq
            raw = np.array(frame.keypoints, dtype=np.float64)
        item = (
            t,
            np.array(command, dtype=np.float64),
            self._hand_kp,
            raw,
            self._lat_max,
            self._dt_max,
            c["dropped"],
        )
        self._lat_max = self._dt_max = math.nan
        self._hand_kp = None
        c["offered"] += 1
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            c["dropped"] += 1

    # -- viewer thread ---------------------------------------------------------------------------
    def _log_static(self, points, faces, pose) -> None:
        rr, s = self.rr, self.stream
        s.log("robot/command", rr.SeriesLines(names=self.joint_names), static=True)
        if points is None:
            return
        pose = np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64)
        s.log("world/object", rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]), static=True)
        pts = np.asarray(points, dtype=np.float32)
        if faces is not None:
            tri = np.asarray(faces, dtype=np.uint32)
            s.log("world/object", rr.Mesh3D(vertex_positions=pts, triangle_indices=tri), static=True)
        else:
            s.log("world/object", rr.Points3D(pts, radii=0.001, colors=(180, 180, 180)), static=True)

    def _hand(self, where: str, kp: np.ndarray, color: tuple[int, int, int]) -> None:
        rr, s = self.rr, self.stream
        ok = np.isfinite(kp).all(1)
        s.log(f"world/{where}/keypoints", rr.Points3D(kp[ok], radii=0.004, colors=color))
        s.log(f"world/{where}/bones", rr.LineStrips3D(bone_strips(kp), radii=0.0015, colors=color))

    def _log(self, item: tuple) -> None:
        t, command, hand, raw, lat, dt, dropped = item
        rr, s = self.rr, self.stream
        s.set_time("time", duration=float(t))
        if raw is not None:
            self._hand("tracker", raw, TRACKER_COLOR)
        if hand is not None:
            self._hand("hand", hand, HAND_COLOR)
        s.log("robot/command", rr.Scalars(command))
        if lat == lat:
            s.log("timing/latency_ms", rr.Scalars(lat * 1e3))
        if dt == dt:
            s.log("timing/tick_dt_ms", rr.Scalars(dt * 1e3))
        s.log("timing/dropped", rr.Scalars(float(dropped)))

    def _run(self) -> None:
        while not (self._stop.is_set() and self._queue.empty()):
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                self._log(item)
            except Exception as exc:  # the view is given up; the run goes on
                self.error = f"{type(exc).__name__}: {exc}"
                log.exception("--view: logging to rerun failed; the view stops here")
                return
            self.counts["logged"] += 1

    def close(self, timeout: float = 5.0) -> dict[str, Any]:
        """Log what is queued (up to ``timeout`` s), flush and close the stream; :meth:`stats`."""
        self._closed = True
        self._stop.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            self.error = self.error or f"the viewer thread did not finish within {timeout:g} s"
            log.error("--view: %s; the view may be incomplete", self.error)
        else:
            try:
                self.stream.flush(timeout_sec=timeout)
                self.stream.disconnect()
            except Exception as exc:
                self.error = self.error or f"closing the rerun stream failed: {type(exc).__name__}: {exc}"
                log.exception("--view: closing the rerun stream failed")
        return self.stats()

    def stats(self) -> dict[str, Any]:
        return {
            "viewer": "rerun",
            "save": None if self.save_path is None else str(self.save_path),
            **self.counts,
            "queued": self._queue.qsize(),
            "error": self.error,
        }


def make_view(
    save: Path | None,
    joint_names: Sequence[str],
    *,
    tracker: Any = None,
    side: str = "right",
    object_spec: str | None = None,
    gaussians_path: str | None = None,
    object_pose: np.ndarray | None = None,
) -> RerunView:
    """The CLI's view: the tracker's newest frame of ``side`` as the raw frames, and the object
    (``--object``: its mesh, else the Gaussians' centres) at ``object_pose`` in the tracker's frame."""
    rr = load_rerun()  # before loading anything: the error names the extra
    points = faces = None
    if object_spec is not None:
        from gshoi.data.object_spec import load_object_mesh

        mesh = load_object_mesh(object_spec)
        points, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    elif gaussians_path is not None:
        from gshoi.gaussians.ply import read_ply

        points = read_ply(gaussians_path).means.detach().cpu().numpy()
    latest = getattr(tracker, "latest", None)
    source = None if latest is None else (lambda: latest(side, max_age=math.inf))
    return RerunView(
        save,
        joint_names,
        frame_source=source,
        object_points=points,
        object_faces=faces,
        object_pose=object_pose,
        rr=rr,
    )
