"""The teleop loop's safety rules: a state machine from tracking events to a safe command.

Every tick the loop tells :class:`Supervisor` what happened (a new frame passed the gates and
the IK, a new frame was refused, nothing new arrived, the tracker lost its device) and the
target the pipeline computed; the supervisor answers with the command to send. The rules
(docs/teleop.md, "Safety"):

* **wait**: at start the hand holds its present position until ``reengage_s`` of valid
  tracking, then **ramps** from there to the target (smoothstep over ``ramp_s``).
* **hold**: a refused frame (confidence or hand-side gate, NaN/Inf, IK failure) or a lost
  tracker holds the last command on the same tick. A valid frame before ``hold_after_s`` without
  one resumes tracking (a glitch).
* **watchdog**: no valid frame for ``hold_after_s`` → hold, and the hand follows again only
  after ``reengage_s`` of uninterrupted valid tracking (**reengage**: the loop resets its
  filters and warm starts when that period starts), then ramps in; for ``rest_after_s`` →
  **rest**: ease to the rest pose over ``rest_ease_s``.
* every command then goes through :class:`hardware.servo.base.CommandFilter` (the servo's
  own filter): NaN/huge values held, joint limits, per-step cap, so that nothing the loop
  computes can leave the limits or jump more than ``max_step_rad`` per tick.

The supervisor only sees times it is given: the same inputs give the same commands, which is
what makes a recorded run replay exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hardware.servo.base import CommandFilter

from .config import TeleopConfig

STATES = ("wait", "ramp", "track", "hold", "reengage", "rest")
STATE_CODE = {s: i for i, s in enumerate(STATES)}
#: What happened this tick (besides the tracker's connection state).
EVENTS = ("valid", "refused", "none")


def smoothstep(u: float) -> float:
    """0 → 1 with zero slope at both ends; u is clipped into [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


@dataclass(frozen=True)
class Decision:
    """The supervisor's answer for one tick."""

    command: np.ndarray  # [J] rad: safe to send (limits, step cap applied)
    state: str  # one of STATES
    reset_filters: bool  # the loop must reset its filters and warm starts after this tick
    following: bool  # the command follows the tracked target (ramp or track)


class Supervisor:
    """Safety state machine (module docstring). ``start``: [J] the hand's present position."""

    def __init__(
        self,
        config: TeleopConfig,
        lower: np.ndarray,
        upper: np.ndarray,
        max_step: float,
        start: np.ndarray,
        rest: np.ndarray | None = None,
        reject_abs: float = 2.0 * math.pi,
    ) -> None:
        self.cfg = config
        self.lower = np.asarray(lower, dtype=np.float64)
        self.upper = np.asarray(upper, dtype=np.float64)
        self.filter = CommandFilter(self.lower, self.upper, max_step, reject_abs)
        start = np.asarray(start, dtype=np.float64)
        if not np.isfinite(start).all():  # a servo that never answered: assume mid-range
            start = np.where(np.isfinite(start), start, np.clip(0.0, self.lower, self.upper))
        self.command = start.copy()  # the last command (in effect)
        if rest is None or len(rest) == 0:
            rest = np.zeros_like(self.lower)
        self.rest = np.clip(np.asarray(rest, dtype=np.float64), self.lower, self.upper)
        self.state = "wait"
        self.counts = {
            "holds": 0,
            "tracking_lost": 0,
            "rests": 0,
            "reengages": 0,
            "ramps": 0,
            "held_ticks": 0,
        }
        self._last_valid_t = -math.inf
        self._target: np.ndarray | None = None  # the last valid target
        self._valid_since: float | None = None  # start of the current valid-tracking period
        self._tripped = False  # the watchdog fired: re-engaging needs a valid period
        self._counted = False  # this loss episode was counted in tracking_lost
        self._resting = False
        self._rest_from = self.command.copy()
        self._rest_t0 = 0.0
        self._ramp_from = self.command.copy()
        self._ramp_t0 = 0.0

    # -- helpers -----------------------------------------------------------------------------
    def _enter(self, state: str) -> None:
        if state == self.state:
            return
        if state == "hold":
            self.counts["holds"] += 1
        elif state == "rest":
            self.counts["rests"] += 1
        elif state == "reengage":
            self.counts["reengages"] += 1
        elif state == "ramp":
            self.counts["ramps"] += 1
        self.state = state

    def _lost_episode(self, flag: bool) -> None:
        """Count one tracking loss per episode (lost device or watchdog), not per tick."""
        if flag and not self._counted:
            self._counted = True
            self.counts["tracking_lost"] += 1

    def _idle(self, t: float) -> np.ndarray:
        """What a non-following state sends: the held command, or the ease to rest."""
        if not self._resting:
            return self.command
        u = smoothstep((t - self._rest_t0) / self.cfg.rest_ease_s)
        return self._rest_from + u * (self.rest - self._rest_from)

    def _start_rest(self, t: float) -> None:
        if not self._resting:
            self._resting = True
            self._rest_from = self.command.copy()
            self._rest_t0 = t
        self._enter("rest")

    def _start_ramp(self, t: float) -> None:
        self._ramp_from = self.command.copy()
        self._ramp_t0 = t
        self._resting = False
        self._tripped = False
        self._counted = False
        self._valid_since = None
        self._enter("ramp")

    # -- the tick ------------------------------------------------------------------------------
    def step(
        self,
        t: float,
        event: str,
        target: np.ndarray | None = None,
        *,
        frame_time: float | None = None,
        lost: bool = False,
    ) -> Decision:
        """One tick at time ``t``: ``event`` in :data:`EVENTS` (``target`` [J] with "valid",
        ``frame_time`` its frame's timestamp, default ``t``); ``lost``: the tracker's device is gone."""
        if event not in EVENTS:
            raise ValueError(f"unknown event {event!r}")
        if event == "valid" and (target is None or not np.isfinite(target).all()):
            event = "refused"  # never follow a non-finite target
        if event == "valid":
            self._last_valid_t = t if frame_time is None else min(float(frame_time), t)
            self._target = np.asarray(target, dtype=np.float64)
        bad = event == "refused" or lost
        gap = t - self._last_valid_t
        reset = False
        s = self.state
        if s in ("track", "ramp"):
            if bad or gap >= self.cfg.hold_after_s:
                self._tripped = gap >= self.cfg.hold_after_s
                self._lost_episode(lost or self._tripped)
                self._enter("hold")
                self._valid_since = None
        elif s == "hold":
            if gap >= self.cfg.hold_after_s and not self._tripped:
                self._tripped = True
            self._lost_episode(lost or self._tripped)
            if gap >= self.cfg.rest_after_s:
                self._start_rest(t)
            elif event == "valid" and not bad:
                if self._tripped:
                    self._enter("reengage")
                    self._valid_since = t
                    reset = True
                else:
                    self._enter("track")  # a glitch shorter than hold_after_s
                    self._counted = False
        elif s in ("wait", "reengage", "rest"):
            if s != "wait" and gap >= self.cfg.rest_after_s:
                self._start_rest(t)
            if bad or gap >= self.cfg.hold_after_s:
                if self._valid_since is not None:
                    reset = True  # the period broke: start over with fresh filters
                self._valid_since = None
            elif event == "valid":
                if self._valid_since is None:
                    self._valid_since = t
                    reset = s != "wait"
                    if s == "rest":
                        self._enter("reengage")
                elif t - self._valid_since >= self.cfg.reengage_s - 1e-9:
                    self._start_ramp(t)
        # the command of the state we are in now
        if self.state == "track":
            raw = self._target
        elif self.state == "ramp":
            u = smoothstep((t - self._ramp_t0) / self.cfg.ramp_s)
            raw = self._ramp_from + u * (self._target - self._ramp_from)
            if u >= 1.0:
                self._enter("track")
        else:
            raw = self._idle(t)
            if self.state in ("hold", "reengage", "wait") or self._resting:
                self.counts["held_ticks"] += 1
        res = self.filter.apply(raw, self.command)
        self.command = res.command
        following = self.state in ("track", "ramp")
        return Decision(self.command.copy(), self.state, reset, following)
