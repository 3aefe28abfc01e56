"""``--denoise trigger``: denoise the last window on a trigger, ease into the result, hold it.

The paper's user-study flow. The control thread feeds every solved IK pose into a short
history (:meth:`TriggerDenoise.push`); on a trigger (:meth:`trigger`: a key on stdin, a glove
button, an API call) the last ``denoise_frames`` poses, resampled at ``denoise_fps``, go to a
worker thread that runs the full pipeline (:func:`make_denoise_fn`: J2GS + diffusion + GDP
through :class:`gshoi.denoiser.Denoiser`) and turns its last frame into joint targets. The
control thread never waits: each tick :meth:`step` returns the live target until the result
is there, then eases into it over ``trigger_ease_s`` and holds it until :meth:`release`,
then eases back to the live target. The safety supervisor still has the last word.

In stepped (replay) mode the worker runs inline (``synchronous=True``), so a replay is
deterministic; the denoise time is measured either way (``stats()["denoise_ms"]``).

``--denoise online`` (:func:`make_online_fn`): every accepted frame's keypoints go through the
online denoiser (:class:`gshoi.online.OnlineDenoiser`), before the retargeting, in the object's
frame, in a worker that the control thread never waits for (:mod:`hardware.teleop.online`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from .config import TeleopConfig
from .safety import smoothstep
from .timing import Ring

log = logging.getLogger(__name__)

#: (poses [F, 16, 3], trans [F, 3], fps) → the denoised last frame: (joint targets [J], pose
#: [16, 3], trans [3]) in the tracker's frame.
DenoiseFn = Callable[[np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray, np.ndarray]]
#: (keypoints [21, 3] in the tracker's frame, frame time s) → denoised keypoints [21, 3], same frame.
OnlineFn = Callable[[np.ndarray, float], np.ndarray]
PHASES = ("idle", "pending", "ease_in", "hold", "ease_out")


def make_online_fn(online: Any, object_pose: np.ndarray | None = None) -> OnlineFn:
    """An :data:`OnlineFn` over a :class:`gshoi.online.OnlineDenoiser` (``online.step(kp, t)``).

    ``object_pose`` [4, 4] maps the object's frame into the tracker's (default identity); each
    frame goes into the object's frame, is denoised with its time, and comes back. The
    function's ``reset()`` resets the denoiser's past (the loop's re-engagement calls it).
    """
    return _ObjectFrameOnline(online, np.eye(4) if object_pose is None else object_pose)


class _ObjectFrameOnline:
    def __init__(self, online: Any, object_pose: np.ndarray) -> None:
        M = np.asarray(object_pose, dtype=np.float64)
        self.online, self.R, self.t = online, M[:3, :3], M[:3, 3]

    def __call__(self, keypoints: np.ndarray, t_frame: float) -> np.ndarray:
        kp_obj = (np.asarray(keypoints, dtype=np.float64) - self.t) @ self.R  # Rᵀ (x − t), row vectors
        return self.online.step(kp_obj, t=t_frame) @ self.R.T + self.t

    def reset(self) -> None:
        self.online.reset()


class TriggerDenoise:
    """The trigger state machine and its worker (module docstring)."""

    def __init__(
        self, fn: DenoiseFn, config: TeleopConfig, *, synchronous: bool = False, deferred: bool = False
    ) -> None:
        self.fn = fn
        self.cfg = config
        self.synchronous = synchronous
        self.deferred = deferred  # synchronous results wait for deliver() (a replay's recorded tick)
        self._held: tuple[int, np.ndarray | None] | None = None
        self.pose: np.ndarray | None = None  # the denoised pose [16, 3] and trans [3] in effect
        self.trans: np.ndarray | None = None
        self._hist: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=4096)
        self._lock = threading.Lock()
        self._want_trigger = False
        self._want_release = False
        self.phase = "idle"
        self.consumed: list[str] = []  # the requests the last step() took (what a recording keeps)
        self._result: np.ndarray | None = None  # denoised target [J]
        self._job_id = 0
        self._ready: tuple[int, np.ndarray | None] | None = None
        self._t0 = 0.0
        self._ease_from: np.ndarray | None = None
        self.times = Ring(1000)
        self.counts = {"triggers": 0, "releases": 0, "results": 0, "failures": 0, "ignored": 0}
        self.last_error: str | None = None
        self._jobs: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=1)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if not synchronous:
            self._thread = threading.Thread(target=self._worker, name="teleop-denoise", daemon=True)
            self._thread.start()

    # -- API (any thread) ----------------------------------------------------------------------
    def trigger(self) -> None:
        """Denoise the last window and ease into it (ignored while one is in progress)."""
        with self._lock:
            self._want_trigger = True

    def release(self) -> None:
        """Let go of the denoised pose: ease back to live tracking."""
        with self._lock:
            self._want_release = True

    def toggle(self) -> None:
        """Trigger when idle, release otherwise (one key or button does both)."""
        if self.phase == "idle":
            self.trigger()
        else:
            self.release()

    def deliver(self) -> None:
        """Deferred synchronous mode: publish the computed result now."""
        if self._held is not None:
            self._ready, self._held = self._held, None

    @property
    def ready(self) -> bool:
        """True when a result waits to be applied (the control thread applies it next tick)."""
        return self._ready is not None

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5.0)

    # -- control thread ------------------------------------------------------------------------
    def push(self, t: float, pose: np.ndarray, trans: np.ndarray) -> None:
        """One solved IK frame (tracker frame: pose [16, 3] axis-angle, trans [3])."""
        self._hist.append((float(t), np.asarray(pose, dtype=np.float64), np.asarray(trans, dtype=np.float64)))

    def window(self, t_end: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The last ``denoise_frames`` poses at ``denoise_fps`` (nearest recorded frame), or None."""
        if len(self._hist) < 2:
            return None
        ts = np.array([h[0] for h in self._hist])
        want = t_end - np.arange(self.cfg.denoise_frames)[::-1] / self.cfg.denoise_fps
        idx = np.clip(np.searchsorted(ts, want), 0, len(ts) - 1)
        prev = np.clip(idx - 1, 0, len(ts) - 1)
        idx = np.where(np.abs(ts[prev] - want) < np.abs(ts[idx] - want), prev, idx)
        poses = np.stack([self._hist[i][1] for i in idx])
        trans = np.stack([self._hist[i][2] for i in idx])
        return poses, trans

    def step(self, t: float, live: np.ndarray | None) -> tuple[np.ndarray | None, bool]:
        """This tick's target (``live`` until a result is applied) and whether the denoised pose
        shapes it (easing in, holding or easing out)."""
        with self._lock:
            trig, rel = self._want_trigger, self._want_release
            self._want_trigger = self._want_release = False
        self.consumed = [name for name, flag in (("trigger", trig), ("release", rel)) if flag]
        if trig:
            if self.phase == "idle":
                win = self.window(t)
                if win is None:
                    self.counts["ignored"] += 1
                    log.warning("trigger: no tracked frames to denoise yet")
                else:
                    self.counts["triggers"] += 1
                    self._job_id += 1
                    self.phase = "pending"
                    self._submit(self._job_id, *win)
            else:
                self.counts["ignored"] += 1
        if rel and self.phase != "idle":
            self.counts["releases"] += 1
            if self.phase == "pending":
                self.phase = "idle"  # the result, when it comes, is dropped
            else:
                self._begin("ease_out", t, self._current(t, live))
        if self.phase == "pending":
            ready = self._ready
            if ready is not None and ready[0] == self._job_id:
                self._ready = None
                if ready[1] is None:
                    self.phase = "idle"
                    self.pose = self.trans = None
                else:
                    self._result, self.pose, self.trans = ready[1]
                    self._begin("ease_in", t, live if live is not None else self._result)
        out = self._current(t, live)
        if self.phase in ("ease_in", "ease_out") and t - self._t0 >= self.cfg.trigger_ease_s:
            self.phase = "hold" if self.phase == "ease_in" else "idle"
            if self.phase == "idle":
                self.pose = self.trans = None
        return out, self.phase in ("ease_in", "hold", "ease_out")

    def _begin(self, phase: str, t: float, start: np.ndarray | None) -> None:
        self.phase, self._t0 = phase, t
        self._ease_from = None if start is None else np.asarray(start, dtype=np.float64).copy()

    def _current(self, t: float, live: np.ndarray | None) -> np.ndarray | None:
        u = smoothstep((t - self._t0) / self.cfg.trigger_ease_s)
        if self.phase == "ease_in" and self._ease_from is not None:
            return self._ease_from + u * (self._result - self._ease_from)
        if self.phase == "hold":
            return self._result
        if self.phase == "ease_out" and self._ease_from is not None:
            if live is None:
                return self._ease_from
            return self._ease_from + u * (live - self._ease_from)
        return live

    # -- worker --------------------------------------------------------------------------------
    def _submit(self, job: int, poses: np.ndarray, trans: np.ndarray) -> None:
        if self.synchronous:
            res = (job, self._run(poses, trans))
            if self.deferred:
                self._held = res
            else:
                self._ready = res
        else:
            self._jobs.append((job, poses, trans))
            self._wake.set()

    def _run(self, poses: np.ndarray, trans: np.ndarray):
        t0 = time.perf_counter()
        try:
            q, pose, tr = self.fn(poses, trans, self.cfg.denoise_fps)
            q = np.asarray(q, dtype=np.float64)
            pose, tr = np.asarray(pose, dtype=np.float64), np.asarray(tr, dtype=np.float64)
            if not (np.isfinite(q).all() and np.isfinite(pose).all() and np.isfinite(tr).all()):
                raise ValueError("the denoised target is not finite")
        except Exception as exc:  # a failed denoise leaves the hand tracking live
            self.counts["failures"] += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            log.error("trigger denoise failed (%s); staying on live tracking", self.last_error)
            return None
        self.times.add(time.perf_counter() - t0)
        self.counts["results"] += 1
        return q, pose.reshape(16, 3), tr.reshape(3)

    def _worker(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            while self._jobs and not self._stop.is_set():
                job, poses, trans = self._jobs.popleft()
                self._ready = (job, self._run(poses, trans))

    def stats(self) -> dict[str, Any]:
        p50, p99 = self.times.percentiles()
        v = self.times.values()
        return {
            **self.counts,
            "phase": self.phase,
            "denoise_ms": {
                "p50": None if p50 is None else round(p50 * 1e3, 2),
                "p99": None if p99 is None else round(p99 * 1e3, 2),
                "max": round(float(v.max()) * 1e3, 2) if len(v) else None,
                "count": self.times.count,
            },
            "last_error": self.last_error,
        }


def make_denoise_fn(
    denoiser: Any,
    gaussians: Any,
    to_target: Callable[[np.ndarray], np.ndarray],
    *,
    object_pose: np.ndarray | None = None,
    side: str = "right",
) -> DenoiseFn:
    """A :data:`DenoiseFn` over :class:`gshoi.denoiser.Denoiser` (the full pipeline).

    ``object_pose`` [4, 4] maps the object's frame into the tracker's (default identity); the
    window goes into the object's frame, is denoised, and the last frame's keypoints (hand FK,
    tracker frame) become joint targets through ``to_target`` (keypoints [21, 3] → [J]).
    """
    import torch

    from gshoi import geometry as geo
    from gshoi.data.track import PoseTrack
    from gshoi.hand import OpenHand

    hand = OpenHand(side=side)
    with torch.no_grad():
        p0 = hand.rest_keypoints()[0].double().numpy()
    M = np.eye(4) if object_pose is None else np.asarray(object_pose, dtype=np.float64)
    Ro, to = M[:3, :3], M[:3, 3]

    def transform(pose: np.ndarray, trans: np.ndarray, R: np.ndarray, t: np.ndarray):
        """Move a hand [F, 16, 3] / [F, 3] rigidly by x → R x + t (the wrist turns about p0)."""
        Rg = geo.axis_angle_to_matrix(torch.from_numpy(pose[:, 0]).double()).numpy()
        out = pose.copy()
        out[:, 0] = geo.matrix_to_axis_angle(torch.from_numpy(R @ Rg)).numpy()
        wrist = (p0 + trans) @ R.T + t
        return out, wrist - p0

    def fn(poses: np.ndarray, trans: np.ndarray, fps: float) -> np.ndarray:
        po, tro = transform(poses, trans, Ro.T, -Ro.T @ to)
        track = PoseTrack.from_pose(
            hand, torch.from_numpy(po).float(), torch.from_numpy(tro).float(), fps=fps, side=side
        )
        res = denoiser(track, gaussians)
        out = res.track
        pose = np.concatenate([out.global_orient[-1:, None], out.finger_pose[-1:]], axis=1).astype(np.float64)
        pt, tt = transform(pose, np.asarray(out.trans[-1:], dtype=np.float64), Ro, to)
        with torch.no_grad():
            kp = hand.forward(torch.from_numpy(pt).float(), torch.from_numpy(tt).float()).keypoints[0]
        return to_target(kp.double().numpy()), pt[0], tt[0]

    return fn
