"""The teleop control loop: tracker → streaming IK → filter → retarget → trigger denoise → safety
→ servo, with the online denoiser beside it.

Threads (docs/teleop.md has the diagram): the tracker's reader thread publishes frames; the
control thread (:meth:`TeleopLoop.start`) ticks at ``rate_hz`` and runs :meth:`TeleopLoop.tick`
on the newest frame; the online and trigger denoisers' workers, the recorder's writer and the
status line each have their own thread, so that nothing slow or blocking runs on the control
thread.

Online mode (:mod:`hardware.teleop.online`): a new frame goes out at once through the IK, and
its tracker keypoints go to the online denoiser's worker; when the denoised keypoints are back
(a later tick, or at once in stepped mode) they go through an IK and filter of their own (warm
starts and filter state that see only denoised frames) and the frame goes out again, denoised.
The denoiser takes the tracker's keypoints, as it was trained: on the shipped ``anchor``
checkpoint's validation tracks, denoising before the IK gave 8.17 mm against 8.43 after it
(IK alone 8.68).

Each tick is timed per stage (:data:`STAGES`); a tick that ends after the next one was due is an
overrun (counted, and the missed ticks are skipped rather than bunched). Latency is measured
from the tracker frame's timestamp (host clock at receipt) to the return of the servo write.

The same :meth:`TeleopLoop.tick` runs in *stepped* mode (:meth:`TeleopLoop.run_stepped`): times
and frames come from a recording (:mod:`hardware.teleop.replay`) instead of the wall clock and
the tracker thread, so a replay with the same settings sends the same commands.

Lifecycle (lerobot-style): ``with TeleopLoop(...) as loop: loop.wait(seconds)`` connects the
servo hand (torque on), reads its present position (the ramp starts there), connects the
tracker and starts the control thread; leaving the block by any path — the end of ``wait``,
an exception in either thread, SIGINT/SIGTERM turned into :meth:`request_stop` — stops the
thread and disables torque (:meth:`close`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import GshoiError
from hardware.servo.base import ServoHand
from hardware.servo.playback import leap_to_config
from hardware.trackers.base import HandFrame

from . import report
from .config import TeleopConfig
from .denoise import OnlineFn, TriggerDenoise
from .oneeuro import HandOneEuro
from .online import OnlineChain
from .record import FLAG_CONNECTED, FLAG_NEW_FRAME, FLAG_TRIGGER, Recorder
from .safety import STATE_CODE, STATES, Supervisor
from .timing import Ring, StageTimes, StatusLine, set_rt_priority

log = logging.getLogger(__name__)

STAGES = (
    "read",
    "ik",
    "filter",
    "online",
    "retarget",
    "denoise",
    "safety",
    "send",
    "observe",
    "record",
    "tick",
)
#: A tick observer: called on the control thread after the servo write with the tick's time, the
#: command in effect and the hand keypoints (IK, after the filter; tracker frame) of this tick's
#: accepted frame (None otherwise). It must
#: not block (hand the data to a worker: the video writer, force feedback).
Observer = Callable[[float, np.ndarray, "np.ndarray | None"], None]
#: Glove buttons that toggle the trigger denoiser (LucidGloves names).
TRIGGER_BUTTONS = ("trigger", "a")


@dataclass
class Step:
    """What one tick sees: its time, the newest frame of the side, the tracker's connection,
    the frames to record, and (stepped mode) the recorded trigger events of this tick."""

    t: float
    frame: HandFrame | None
    connected: bool = True
    new_frames: list[HandFrame] = field(default_factory=list)
    events: tuple[str, ...] = ()


class TeleopLoop:
    """The control loop (module docstring).

    Args:
        tracker: a :class:`hardware.trackers.base.Tracker` (live mode; None for stepped only).
        servo: a :class:`hardware.servo.base.ServoHand`, not yet connected.
        config: the loop's settings.
        ik: a :class:`gshoi.hand.stream_ik.StreamingIK` (default: built for ``config.side``).
        retargeter: a :class:`hardware.retarget.LeapRetargeter` (default: a new one).
        denoise_fn: the trigger mode's :data:`hardware.teleop.denoise.DenoiseFn`.
        online_fn: the online mode's :data:`hardware.teleop.denoise.OnlineFn`, run by an
            :class:`hardware.teleop.online.OnlineChain` (a worker; inline in stepped mode).
        record: write a recording here (:mod:`hardware.teleop.record`).
        header: extra header fields for the recording (tracker and servo specs...).
        status: show the one-line status on stderr.
        clock: the live clock (the trackers' ``time.monotonic``).
        observers: :data:`Observer` callables run after every servo write; one that raises is
            logged and dropped (the loop goes on).
    """

    def __init__(
        self,
        tracker,
        servo: ServoHand,
        config: TeleopConfig,
        *,
        ik=None,
        retargeter=None,
        denoise_fn=None,
        online_fn: OnlineFn | None = None,
        record: str | Path | None = None,
        header: dict[str, Any] | None = None,
        status: bool = True,
        clock: Callable[[], float] = time.monotonic,
        observers: Iterable[Observer] = (),
    ) -> None:
        if config.denoise == "online" and online_fn is None:
            raise GshoiError("--denoise online needs the online denoiser and an object (--object OBJ.ply)")
        if config.denoise == "trigger" and denoise_fn is None:
            raise GshoiError("--denoise trigger needs the denoiser and an object (--object OBJ.ply)")
        self.tracker = tracker
        self.servo = servo
        self.cfg = config
        self.clock = clock
        if ik is None:
            from gshoi.hand import OpenHand
            from gshoi.hand.stream_ik import StreamingIK

            ik = StreamingIK(OpenHand(side=config.side), iterations=config.ik_iterations)
        self.ik = ik
        if retargeter is None:
            from hardware.retarget import LeapRetargeter

            retargeter = LeapRetargeter()
        self.retargeter = retargeter
        leap_to_config(np.zeros((1, 16)), servo.config)  # every joint must have a LEAP source
        self.filter = (
            HandOneEuro(
                config.oneeuro_min_cutoff,
                config.oneeuro_beta_wrist,
                config.oneeuro_beta_fingers,
                config.oneeuro_d_cutoff,
            )
            if config.filter == "oneeuro"
            else None
        )
        self._denoise_fn = denoise_fn
        self._online_fn = online_fn if config.denoise == "online" else None
        self.online: OnlineChain | None = None
        self.denoise: TriggerDenoise | None = None
        self._record_path = None if record is None else Path(record)
        self._header = dict(header or {})
        self.recorder: Recorder | None = None
        self._show_status = status
        self._status: StatusLine | None = None
        self.times = StageTimes(STAGES)
        self.latency = Ring()
        #: where the latency goes (live mode): the frame's age when its tick starts (waiting for
        #: the tick), and how late each tick starts after it was due (the OS waking the thread)
        self.frame_age = Ring()
        self.wake_late = Ring()
        self.supervisor: Supervisor | None = None
        self.counts: dict[str, int] = {"ticks": 0, "frames": 0, "overruns": 0, "refused": 0}
        self.refused: dict[str, int] = {}
        self.state_ticks = dict.fromkeys(STATES, 0)
        self._last_seq = 0
        self._buttons: frozenset[str] = frozenset()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.stop_reason: str | None = None
        self._t_first: float | None = None
        self._t_last: float | None = None
        self._wall0 = 0.0
        self._opened = False
        self.mode = "live"
        self.last_command: np.ndarray | None = None
        #: the frame whose keypoints this tick used (None on ticks without an accepted frame);
        #: an observer reads it to know which frame its ``keypoints`` came from
        self.accepted_frame: HandFrame | None = None
        self.observers: list[Observer] = list(observers)
        self.observer_errors = 0
        self.rt_priority_applied = 0  # the control thread's SCHED_FIFO priority (0: normal)

    # -- lifecycle -------------------------------------------------------------------------------
    def open(
        self, *, stepped: bool = False, start_position: np.ndarray | None = None, deferred: bool = False
    ) -> TeleopLoop:
        """Connect the servo hand (torque on) and read where it is; set up the recorder."""
        self.mode = "stepped" if stepped else "live"
        self.ik.warmup()
        warm_retarget = getattr(self.retargeter, "warmup", None)
        if warm_retarget is not None:  # compile (or load) the kernel before the first tick
            warm_retarget()
        self.servo.connect()
        self._opened = True
        present = self.servo.read().position if start_position is None else np.asarray(start_position, float)
        c = self.servo.config
        rest = np.asarray(self.cfg.rest_pose, dtype=np.float64) if self.cfg.rest_pose else None
        if rest is not None and rest.shape != (c.num_joints,):
            raise GshoiError(
                f"teleop config: rest_pose has {rest.size} angles, the hand has {c.num_joints} joints"
            )
        self.supervisor = Supervisor(
            self.cfg, c.lower, c.upper, c.max_step_rad, present, rest, c.reject_abs_rad
        )
        self.last_command = self.supervisor.command.copy()
        if self._denoise_fn is not None and self.cfg.denoise == "trigger":
            self.denoise = TriggerDenoise(self._denoise_fn, self.cfg, synchronous=stepped, deferred=deferred)
        if self._online_fn is not None:
            self.online = OnlineChain(self._online_fn, self.ik, self.filter, self.times, synchronous=stepped)
            self.online.warmup()
        if self._record_path is not None:
            header = {
                **self._header,
                "side": self.cfg.side,
                "rate_hz": self.cfg.rate_hz,
                "joint_names": list(c.joint_names),
                "lower": c.lower.tolist(),
                "upper": c.upper.tolist(),
                "max_step_rad": c.max_step_rad,
                "start_position": self.supervisor.command.tolist(),
                "config": self.cfg.to_dict(),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "mode": self.mode,
            }
            self.recorder = Recorder(self._record_path, header, self.cfg.record_flush_s)
        return self

    def start(self) -> TeleopLoop:
        """Live mode: open, connect the tracker, start the control thread and the status line."""
        if not self._opened:
            self.open()
        self.tracker.connect()
        if self._show_status:
            self._status = StatusLine(self.status_text, self.cfg.status_interval_s).start()
        self._thread = threading.Thread(target=self._run_guarded, name="teleop-control", daemon=True)
        self._thread.start()
        return self

    def __enter__(self) -> TeleopLoop:
        try:
            return self.start()
        except BaseException:
            self.close()
            raise

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and self.stop_reason is None:
            self.stop_reason = f"{exc_type.__name__}"
        self.close()

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the control thread to stop after its current tick (thread- and signal-safe)."""
        if self.stop_reason is None:
            self.stop_reason = reason
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def wait(self, seconds: float | None = None) -> None:
        """Block until ``seconds`` pass, :meth:`request_stop` or the control thread ends; re-raise
        the control thread's exception, if any (the caller's ``with`` then disables torque)."""
        end = None if seconds is None else time.monotonic() + float(seconds)
        while not self._stop.is_set():
            left = 0.1 if end is None else min(0.1, end - time.monotonic())
            if left <= 0:
                self.request_stop(f"--seconds {seconds:g} reached")
                break
            self._stop.wait(left)
            if self._thread is not None and not self._thread.is_alive():
                break
        if self._error is not None:
            raise self._error

    def close(self) -> None:
        """Stop the control thread, disable torque, close the tracker, recorder and worker. Every
        step runs even if an earlier one fails; torque off comes first."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
            if self._thread.is_alive():
                log.error("the control thread did not stop within 2 s: emergency torque off")
                try:
                    self.servo._emergency_stop()
                except Exception:
                    log.exception("emergency torque off failed")
        try:
            self.servo.disconnect()  # torque off
        except Exception:
            log.exception("servo disconnect failed")
        finally:
            if self._status is not None:
                self._status.stop()
                self._status = None
            if self.tracker is not None:
                try:
                    self.tracker.close()
                except Exception:
                    log.exception("tracker close failed")
            if self.denoise is not None:
                self.denoise.close()
            if self.online is not None:
                self.online.close()
            if self.recorder is not None:
                try:
                    self.recorder.close(self._end_summary())
                except Exception:
                    log.exception("recorder close failed")
                self.recorder = None

    # -- API for triggers (any thread) --------------------------------------------------------------
    def trigger(self) -> None:
        if self.denoise is not None:
            self.denoise.trigger()

    def release(self) -> None:
        if self.denoise is not None:
            self.denoise.release()

    def toggle(self) -> None:
        if self.denoise is not None:
            self.denoise.toggle()

    # -- the live thread ---------------------------------------------------------------------------
    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as exc:  # stop the loop; the caller re-raises after torque off
            log.exception("teleop control thread failed")
            self._error = exc
            self.request_stop(f"error: {type(exc).__name__}: {exc}")

    def _run(self) -> None:
        self.rt_priority_applied = set_rt_priority(self.cfg.rt_priority)
        period = self.cfg.period_s
        t0 = self.clock()
        self._wall0 = time.perf_counter()
        k = 0
        while not self._stop.is_set():
            due = t0 + k * period
            wait = due - self.clock()
            if wait > 0 and self._stop.wait(wait):
                break
            t = self.clock()
            self.wake_late.add(t - due)
            r0 = time.perf_counter()
            st = self.tracker.status(self.cfg.side)
            new = self.tracker.drain() if self.recorder is not None else []
            self.times.add("read", time.perf_counter() - r0)
            self.tick(Step(t, st.frame, st.state != "lost", new))
            k += 1
            late = self.clock() - (t0 + k * period)
            if late > 0:
                self.counts["overruns"] += 1
                k += int(late // period) + 1 if late >= period else 1  # skip, don't bunch
                k -= 1

    # -- stepped mode -----------------------------------------------------------------------------
    def run_stepped(
        self, steps: Iterable[Step], *, pace: bool = False, start_position=None, recorded_events: bool = False
    ) -> dict[str, Any]:
        """Run the ticks of ``steps`` on the calling thread (deterministic; ``pace``: in real time).
        ``recorded_events``: the steps come from a recording, whose ``denoise_ready`` events say
        on which tick each trigger's result was applied (else a result applies on the next tick).
        Opens and closes the loop (torque off at the end, whatever happens)."""
        try:
            self.open(stepped=True, start_position=start_position, deferred=recorded_events)
            self._wall0 = time.perf_counter()
            t_first = None
            for step in steps:
                if self._stop.is_set():
                    break
                if pace:
                    t_first = step.t if t_first is None else t_first
                    wait = self._wall0 + (step.t - t_first) - time.perf_counter()
                    if wait > 0 and self._stop.wait(wait):
                        break
                for ev in step.events:
                    if self.denoise is not None:
                        if ev == "trigger":
                            self.denoise.trigger()
                        elif ev == "release":
                            self.denoise.release()
                        elif ev == "denoise_ready":
                            self.denoise.deliver()
                self.tick(step)
            if self.denoise is not None:
                self.denoise.deliver()
            if self.stop_reason is None:
                self.stop_reason = "end of recording"
        finally:
            self.close()
        return self.stats()

    # -- one tick -----------------------------------------------------------------------------------
    def _gate(self, frame: HandFrame) -> str | None:
        """Why a frame is refused (None: accepted): hand side, NaN/Inf, confidence."""
        if frame.side != self.cfg.side:
            return "wrong_side"
        kp = np.asarray(frame.keypoints, dtype=np.float64)
        conf = frame.confidence_array()
        if kp.shape != (21, 3) or not (np.isfinite(kp).all() and np.isfinite(conf).all()):
            return "nonfinite"
        if float(conf.mean()) < self.cfg.min_confidence:
            return "low_confidence"
        return None

    def _refuse(self, why: str) -> None:
        self.counts["refused"] += 1
        self.refused[why] = self.refused.get(why, 0) + 1

    def _button_edge(self, frame: HandFrame) -> None:
        buttons = frozenset(frame.data.get("buttons", ()) or ())
        pressed = [b for b in TRIGGER_BUTTONS if b in buttons and b not in self._buttons]
        self._buttons = buttons
        if pressed and self.denoise is not None:
            self.denoise.toggle()  # recorded as the trigger or release it becomes

    def tick(self, step: Step) -> np.ndarray:
        """Run one tick (see the module docstring); returns the command in effect."""
        sup = self.supervisor
        if sup is None:
            raise GshoiError("TeleopLoop.tick before open()")
        tick_t0 = time.perf_counter()
        T = self.times
        t, frame = step.t, step.frame
        self._t_first = t if self._t_first is None else self._t_first
        self._t_last = t
        event, target, ik_res, hand_kp = "none", None, None, None
        self.accepted_frame, denoised = None, False
        new = frame is not None and frame.seq != self._last_seq
        if new:
            self._last_seq = frame.seq
            self.counts["frames"] += 1
            if self.mode == "live" and frame.data:
                self._button_edge(frame)
            why = self._gate(frame)
            if why is not None:
                self._refuse(why)
                event = "refused"
            else:
                a = time.perf_counter()
                ik_res = self.ik.step(frame.keypoints, frame.confidence_array())
                T.add("ik", time.perf_counter() - a)
                if not ik_res.solved:
                    self._refuse("ik_failed")
                    event, ik_res = "refused", None
                else:
                    a = time.perf_counter()
                    kp = (
                        ik_res.keypoints
                        if self.filter is None
                        else self.filter(ik_res.keypoints, frame.timestamp)
                    )
                    T.add("filter", time.perf_counter() - a)
                    if self.online is not None:  # never waits (a worker, or inline in stepped mode)
                        kp = self.online.new_frame(frame, kp)
                    hand_kp, self.accepted_frame = kp, frame
                    event, target = self._retarget(kp)
        elif self.online is not None:
            kp = self.online.poll(frame)
            if kp is not None:  # this tick's frame, denoised: the same frame, sent again
                denoised, hand_kp, self.accepted_frame = True, kp, frame
                event, target = self._retarget(kp)
        a = time.perf_counter()
        triggered = synthetic = False
        if self.denoise is not None:
            den = self.denoise
            if ik_res is not None:
                den.push(frame.timestamp, ik_res.pose, ik_res.trans)
            phase0 = den.phase
            shaped, triggered = den.step(t, target if event == "valid" else sup._target)
            if triggered and shaped is not None:
                target = shaped
                if event == "none" and sup.state in ("track", "ramp"):
                    event, synthetic = "valid", True  # the ease moves on its own schedule
            if self.recorder is not None:
                for req in den.consumed:
                    self.recorder.event(req, tick=self.counts["ticks"], t=t)
                if phase0 == "pending" and den.phase == "ease_in":
                    self.recorder.event("denoise_ready", tick=self.counts["ticks"], t=t)
        T.add("denoise", time.perf_counter() - a)
        a = time.perf_counter()
        frame_time = None
        if event == "valid":  # a synthetic event leaves the watchdog's clock alone
            frame_time = sup._last_valid_t if synthetic else frame.timestamp
        dec = sup.step(t, event, target, frame_time=frame_time, lost=not step.connected)
        T.add("safety", time.perf_counter() - a)
        a = time.perf_counter()
        command = self.servo.send(dec.command)
        done = time.perf_counter()
        T.add("send", done - a)
        if self.online is not None:
            self.online.sent(done, new=new, denoised=denoised, live=self.mode == "live")
        self.last_command = command  # in effect on the device (e.g. rounded to encoder ticks)
        if self.observers:
            a = time.perf_counter()
            self._observe(t, command, hand_kp)
            T.add("observe", time.perf_counter() - a)
        latency = math.nan
        if new and event == "valid" and frame is not None:
            if self.mode == "live":
                latency = self.clock() - frame.timestamp
                self.frame_age.add(t - frame.timestamp)
            else:
                latency = (t - frame.timestamp) + (done - tick_t0)
            self.latency.add(latency)
        if dec.reset_filters:
            self.ik.reset()
            self.retargeter.reset()
            if self.filter is not None:
                self.filter.reset()
            if self.online is not None:
                self.online.reset()
        self.state_ticks[dec.state] += 1
        a = time.perf_counter()
        if self.recorder is not None:
            rec = self.recorder
            for f in step.new_frames:
                rec.frame(f)
            flags = (FLAG_NEW_FRAME if new else 0) | (FLAG_CONNECTED if step.connected else 0)
            flags |= FLAG_TRIGGER if triggered else 0
            den = self.denoise
            rec.tick(
                self.counts["ticks"],
                t,
                frame.timestamp if frame is not None else math.nan,
                frame.seq if frame is not None else 0,
                STATE_CODE[dec.state],
                flags,
                latency,
                ik_pose=None if ik_res is None else ik_res.pose,
                ik_trans=None if ik_res is None else ik_res.trans,
                denoised_pose=den.pose if den is not None and triggered else None,
                denoised_trans=den.trans if den is not None and triggered else None,
                target=target,
                command=dec.command,  # the loop's command (the device may quantise what it applies)
            )
        T.add("record", time.perf_counter() - a)
        T.add("tick", time.perf_counter() - tick_t0)
        self.counts["ticks"] += 1
        return command

    def _retarget(self, kp: np.ndarray) -> tuple[str, np.ndarray | None]:
        """Keypoints [21, 3] → ("valid", joint targets [J]), or ("refused", None) when held."""
        a = time.perf_counter()
        q_leap = self.retargeter.retarget(kp, side=self.cfg.side)
        if self.retargeter.last_info.get("held"):
            self._refuse("retarget_held")
            out = "refused", None
        else:
            out = "valid", leap_to_config(q_leap[None], self.servo.config)[0]
        self.times.add("retarget", time.perf_counter() - a)
        return out

    def _observe(self, t: float, command: np.ndarray, keypoints) -> None:
        for obs in list(self.observers):
            try:
                obs(t, command, keypoints)
            except Exception:
                self.observer_errors += 1
                log.exception("teleop observer %r failed; it is dropped", obs)
                self.observers.remove(obs)

    # -- reporting -----------------------------------------------------------------------------------
    def clear_measures(self) -> None:
        """Forget the timing samples so far, not the counts (a benchmark, after its warm-up)."""
        report.clear_measures(self)

    def status_text(self) -> str:
        """The one-line status: rate, latency, state, drops and holds."""
        return report.status_text(self)

    def _end_summary(self) -> dict[str, Any]:
        return {k: v for k, v in self.stats(brief=True).items() if k not in ("tracker", "servo")}

    def stats(self, brief: bool = False) -> dict[str, Any]:
        """The run's statistics (the ``--stats`` JSON; :func:`hardware.teleop.report.loop_stats`)."""
        return report.loop_stats(self, brief)
