"""A video of a simulated teleop run (``gshoi teleop --servo sim --video RUN.gif``), off the control thread.

The control thread only offers snapshots (:meth:`SimVideo.offer`: a rate check and a copy of
``qpos``, microseconds) into a queue of two that drops the oldest when full; a worker thread
hands each snapshot to a renderer *process* (its own MuJoCo, ``MjData`` and GL context: a GL
driver that hangs or crashes, or a GL context that deadlocks with the simulation's stepping
in one process, as seen in the test suite, takes only that process), and keeps the frames;
:meth:`SimVideo.close` writes the file. Rendering never waits on
the control thread and the control thread never waits on rendering: dropped snapshots are
counted (``dropped``).

Offscreen GL: MuJoCo picks its backend from ``MUJOCO_GL`` when first imported; the CLI sets
``egl`` when the variable is unset (EGL works without a display), and ``LP_NUM_THREADS=1`` (Mesa's
software rasteriser, where there is no GPU, would otherwise take every core from the control
thread); the worker also lowers its own priority (``nice``). If the renderer cannot be
created the video is given up with a logged error and the run goes on (``error`` in
:meth:`stats`). Formats: ``.gif`` (Pillow, palette per frame, one frame per 1/fps) and ``.mp4``
(H.264, yuv420p, through PyAV, the ``video`` extra: :func:`check_video_path` says up front if it
is missing; both written by :func:`gshoi.video.write_video`; each frame is stamped at its run
time on the 1/fps grid, so dropped snapshots leave the video in real time instead of speeding
it up).
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np

from gshoi.errors import GshoiError, require
from gshoi.video import check_video_path, gif_frame, write_video

log = logging.getLogger(__name__)


class SimVideo:
    """Render snapshots of a MuJoCo model in a worker thread; write a GIF/MP4 at the end.

    Args:
        model: the compiled ``mujoco.MjModel`` (read-only here; the worker has its own data).
        path: the output file (.gif or .mp4).
        fps: snapshots per second of simulated/run time kept (others are skipped at once).
        size: (width, height) in pixels.
        camera: camera id or name (default: the free camera).
        max_frames: stop keeping frames after this many (memory bound), with a logged note.
        nice: the worker thread lowers its own CPU priority by this much (Linux: per thread;
            the software GL's threads it starts inherit it), so that on a CPU renderer the
            control thread wins the cores.
        block: :meth:`offer` waits for room instead of dropping (stepped replays, which have no
            deadline: every due frame is rendered). Never for a live run.
    """

    def __init__(
        self,
        model,
        path: str | Path,
        *,
        fps: float = 15.0,
        size: tuple[int, int] = (320, 240),
        camera: int | str = -1,
        max_frames: int = 3600,
        nice: int = 10,
        block: bool = False,
    ) -> None:
        if not (fps > 0 and np.isfinite(fps)):
            raise GshoiError(f"video fps must be positive, got {fps}")
        w, h = (int(size[0]), int(size[1]))
        if not (16 <= w <= 4096 and 16 <= h <= 4096):
            raise GshoiError(f"video size must be 16…4096 pixels per side, got {size}")
        if Path(path).suffix.lower() == ".mp4" and (w % 2 or h % 2):
            raise GshoiError(
                f"--video {path}: MP4 (H.264, yuv420p) needs an even width and height, got {w}x{h}"
            )
        if w > int(model.vis.global_.offwidth) or h > int(model.vis.global_.offheight):
            model.vis.global_.offwidth, model.vis.global_.offheight = max(w, 640), max(h, 480)
        self.model = model
        self.path = check_video_path(path)
        self.fps = float(fps)
        self.size = (w, h)
        self.camera = camera
        self.max_frames = int(max_frames)
        self.nice = int(nice)
        self.block = bool(block)
        self._queue: queue.Queue = queue.Queue(maxsize=2)
        self._frames: list = []
        self._times: list[float] = []
        self._next_t: float | None = None
        self.counts = {"offered": 0, "dropped": 0, "rendered": 0}
        self.render_s = 0.0
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="teleop-video", daemon=True)
        self._thread.start()

    # -- control thread ------------------------------------------------------------------------
    def offer(self, t: float, snapshot) -> bool:
        """Offer a frame at time ``t``; ``snapshot`` is qpos or a callable returning it (called only
        when a frame is due). Never blocks unless ``block``; returns whether it was queued."""
        if self.error is not None or self._stop.is_set():
            return False
        if self._next_t is not None and t < self._next_t - 1e-9:  # (float steps of 1/fps)
            return False
        self._next_t = t + 1.0 / self.fps if self._next_t is None else max(self._next_t + 1.0 / self.fps, t)
        qpos = np.array(snapshot() if callable(snapshot) else snapshot, dtype=np.float64)
        self.counts["offered"] += 1
        if self.block:
            while self._thread.is_alive():
                try:
                    self._queue.put((t, qpos), timeout=0.1)
                    return True
                except queue.Full:
                    continue
            self.counts["dropped"] += 1  # the worker gave up (its error says why)
            return False
        try:
            self._queue.put_nowait((t, qpos))
        except queue.Full:
            try:  # keep the newest: drop the oldest waiting snapshot
                self._queue.get_nowait()
                self.counts["dropped"] += 1
            except queue.Empty:
                pass
            try:
                self._queue.put_nowait((t, qpos))
            except queue.Full:
                self.counts["dropped"] += 1
                return False
        return True

    # -- worker --------------------------------------------------------------------------------
    def _start_renderer(self, tmp: str):
        """The renderer process: its own MuJoCo and GL context (see the module docstring)."""
        import subprocess
        import sys

        mujoco = require("mujoco", "sim")
        mjb = os.path.join(tmp, "model.mjb")
        mujoco.mj_saveModel(self.model, mjb, None)
        env = dict(os.environ)
        env.setdefault("MUJOCO_GL", "egl")
        env.setdefault("PYOPENGL_PLATFORM", env["MUJOCO_GL"])
        env.setdefault("LP_NUM_THREADS", "1")
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        code = "import sys; from sim.video import _render_child; sys.exit(_render_child())"
        w, h = self.size
        argv = [sys.executable, "-c", code, mjb, str(w), str(h), str(self.camera), str(self.nice)]
        return subprocess.Popen(argv, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)  # fmt: skip

    def _run(self) -> None:
        import tempfile

        from PIL import Image

        w, h = self.size
        frame_bytes = w * h * 3
        with tempfile.TemporaryDirectory(prefix="gshoi-video-") as tmp:
            try:
                proc = self._start_renderer(tmp)
            except Exception as exc:  # no mujoco, no disk: give up the video, never the run
                self.error = f"offscreen rendering unavailable: {type(exc).__name__}: {exc}"
                log.error("--video: %s; no video is written", self.error)
                return
            first = True
            try:
                while not (self._stop.is_set() and self._queue.empty()):
                    try:
                        t, qpos = self._queue.get(timeout=0.05)
                    except queue.Empty:
                        continue
                    if len(self._frames) >= self.max_frames:
                        if len(self._frames) == self.max_frames:
                            log.warning("--video: %d frames kept; later frames are dropped", self.max_frames)
                            self._frames.append(None)  # marker: warned once
                        continue
                    a = time.perf_counter()
                    proc.stdin.write(np.ascontiguousarray(qpos, dtype="<f8").tobytes())
                    proc.stdin.flush()
                    raw = _read_exactly(proc.stdout, frame_bytes, RENDER_START_S if first else RENDER_FRAME_S)
                    if raw is None:
                        err = _tail(proc)
                        what = "unavailable" if first else "stopped"
                        self.error = f"offscreen rendering {what}: {err}"
                        log.error("--video: %s (try MUJOCO_GL=egl or osmesa)", self.error)
                        break
                    first = False
                    img = Image.frombytes("RGB", (w, h), raw)
                    self._frames.append(img if self.path.suffix.lower() == ".mp4" else gif_frame(img))
                    self._times.append(t)
                    self.counts["rendered"] += 1
                    self.render_s += time.perf_counter() - a
            except (OSError, ValueError) as exc:  # the renderer died: its pipe is closed
                self.error = f"rendering failed: {type(exc).__name__}: {exc} ({_tail(proc)})"
                log.error("--video: %s; the frames so far are kept", self.error)
            finally:
                try:
                    proc.stdin.close()
                except OSError:
                    pass
                try:
                    proc.wait(5.0)
                except Exception:
                    proc.kill()
                    proc.wait(5.0)

    def close(self) -> dict:
        """Render what is queued, write the file (atomically) and return :meth:`stats`."""
        self._stop.set()
        self._thread.join(10.0)
        frames = [f for f in self._frames if f is not None]
        if frames:
            write_video(self.path, frames, self.fps, times=self._times[: len(frames)])
            log.info("--video: wrote %d frames to %s", len(frames), self.path)
        elif self.error is None:
            self.error = "no frames were rendered"
        return self.stats()

    def stats(self) -> dict:
        n = self.counts["rendered"]
        return {
            "path": str(self.path),
            **self.counts,
            "fps": self.fps,
            "size": list(self.size),
            "render_ms_mean": round(1e3 * self.render_s / n, 3) if n else None,
            "written": bool(n) and self.path.exists(),
            "error": self.error,
        }


#: Seconds the renderer process may take for its first frame (GL start-up) and for each later one.
RENDER_START_S, RENDER_FRAME_S = 30.0, 10.0


def _read_exactly(pipe, n: int, timeout: float) -> bytes | None:
    """``n`` bytes from a pipe within ``timeout`` seconds, or None (closed, or too slow: a hung GL)."""
    import select

    buf = bytearray()
    end = time.monotonic() + timeout
    fd = pipe.fileno()
    while len(buf) < n:
        left = end - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            return None
        chunk = os.read(fd, n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def _tail(proc) -> str:
    """The last line the renderer process wrote on stderr (it is killed if still running)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(5.0)
        return "no frame in time (a hung GL driver?)"
    err = proc.stderr.read().decode(errors="replace").strip().splitlines()
    return err[-1] if err else f"exit status {proc.returncode}"


def _render_child(argv: list[str] | None = None) -> int:
    """The renderer process: ``MODEL.mjb W H CAMERA NICE``; qpos frames (float64) on stdin, RGB
    frames on stdout, until stdin closes. A GL driver that crashes or hangs takes only this
    process with it (the parent times out and keeps the run going)."""
    import sys

    import mujoco

    mjb, w, h, camera, nice = argv or sys.argv[1:]
    if int(nice) > 0 and hasattr(os, "nice"):
        os.nice(int(nice))
    model = mujoco.MjModel.from_binary_path(mjb)
    data = mujoco.MjData(model)
    cam: int | str = int(camera) if camera.lstrip("-").isdigit() else camera
    renderer = mujoco.Renderer(model, height=int(h), width=int(w))
    n = model.nq * 8
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    try:
        while True:
            raw = stdin.read(n)
            if len(raw) < n:
                return 0
            data.qpos[:] = np.frombuffer(raw, dtype="<f8")
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            stdout.write(np.ascontiguousarray(renderer.render(), dtype=np.uint8).tobytes())
            stdout.flush()
    finally:
        renderer.close()
