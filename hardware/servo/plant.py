"""A servo hand whose "device" is a simulated plant: ``--servo sim`` (the MuJoCo LEAP hand).

The hardware layer never imports the simulation (docs/architecture.md); the composition root
(``gshoi/cli``) builds the plant (:class:`sim.leap_hand.LeapHandSim`) and passes it in. Any
object with the :class:`Plant` methods works. The servo interface stays the one of
:class:`~hardware.servo.base.ServoHand`: every command goes through its safety filter (NaN
rejection, joint limits, per-step cap) before the plant sees it, torque off disables the
plant's actuation on every exit path, and the signal handlers are the base class's.

Time: the plant is stepped on the given clock, lazily: each send or read first simulates the
time since the previous call under the command then in effect (so the previous command acted
until now), in whole plant steps; the remainder carries over. A plant whose state turns
non-finite (``finite()`` false) is restarted at the command in effect and counted
(``sim_diverged``): a simulated fault never stops the run or feeds NaN to a reader.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from gshoi.errors import GshoiError

from .base import ServoHand, ServoState
from .config import ServoConfig

log = logging.getLogger(__name__)


class Plant(Protocol):
    """What the adapter needs from a simulated hand (joint arrays in the servo config's order)."""

    joint_names: tuple[str, ...]
    timestep: float

    def reset(self, q: np.ndarray) -> None: ...
    def set_target(self, q: np.ndarray) -> None: ...
    def set_torque(self, on: bool) -> None: ...
    def advance(self, dt: float) -> int: ...
    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


class PlantServoHand(ServoHand):
    """A :class:`ServoHand` driving a simulated plant (module docstring).

    Args:
        config: the hand's servo config (limits, step cap; joint order).
        plant: the simulated hand; its ``joint_names`` must equal the config's.
        clock: seconds (default ``time.monotonic``; stepped replays pass their own).
        initial: the pose the hand starts in (default flat, clipped into the limits).
    """

    def __init__(
        self,
        config: ServoConfig,
        plant: Plant,
        *,
        clock: Callable[[], float] = time.monotonic,
        initial: np.ndarray | None = None,
    ) -> None:
        super().__init__(config)
        if tuple(plant.joint_names) != tuple(config.joint_names):
            raise GshoiError(
                f"simulated hand joints {list(plant.joint_names)} differ from {config.source}'s "
                f"{list(config.joint_names)}"
            )
        self.plant = plant
        self._clock = clock
        q0 = np.zeros(config.num_joints) if initial is None else np.asarray(initial, dtype=np.float64)
        self._q0 = np.clip(q0, config.lower, config.upper)
        self._t = 0.0
        self._carry = 0.0
        self.diverged = 0  # simulation restarts after a non-finite state

    def _advance(self) -> None:
        now = self._clock()
        dt = max(0.0, now - self._t) + self._carry
        self._t = now
        n = self.plant.advance(dt) if dt >= self.plant.timestep else 0
        self._carry = min(max(dt - n * self.plant.timestep, 0.0), self.plant.timestep)
        finite = getattr(self.plant, "finite", None)
        if n and finite is not None and not finite():
            # A diverged simulation (NaN state) never heals by itself: restart it at rest at the
            # command in effect, keep the torque state, and count it (the run goes on).
            self.diverged += 1
            if self.diverged == 1:
                log.error("the simulated hand diverged (non-finite state); restarting it at the command")
            torque = bool(getattr(self.plant, "torque", self.torque_enabled))
            self.plant.reset(self._command)
            self.plant.set_target(self._command)
            self.plant.set_torque(torque)

    def _connect(self) -> None:
        self.plant.reset(self._q0)
        self._command = self._q0.copy()
        self.plant.set_target(self._command)
        self._t, self._carry = self._clock(), 0.0
        self.plant.set_torque(True)
        self.torque_enabled = True

    def _disconnect(self) -> None:
        self._advance()
        self.plant.set_torque(False)

    def _emergency_stop(self) -> None:
        self.plant.set_torque(False)  # no stepping: this may run in a signal handler

    def _write_command(self, command: np.ndarray) -> np.ndarray:
        self._advance()  # the previous command acted until now
        self.plant.set_target(command)
        return command

    def _read_state(self) -> ServoState:
        self._advance()
        q, v, torque = self.plant.state()
        limit = getattr(getattr(self.plant, "config", None), "torque_limit", None) or 1.0
        i_max = self.config.goal_current_ma or 350.0
        current = np.clip(torque / limit, -1.0, 1.0) * i_max  # torque as a share of the current cap
        return ServoState(q, v, current, np.ones(self.num_joints, dtype=bool))

    def contact_forces(self) -> np.ndarray | None:
        """Per robot chain, the plant's contact force with the object (N), or None if it has none."""
        fn = getattr(self.plant, "contact_forces", None)
        return None if fn is None else np.asarray(fn(), dtype=np.float64)

    def _device_stats(self) -> dict:
        p = self.plant
        return {
            "comm_errors": 0,
            "retries": 0,
            "dead_ids": [],
            "plant": type(p).__name__,
            "sim_steps": int(getattr(p, "steps", 0)),
            "sim_time_s": round(float(getattr(p, "time", 0.0)), 4),
            "sim_lag_s": round(float(getattr(p, "lag_s", 0.0)), 4),
            "sim_diverged": self.diverged,
        }
