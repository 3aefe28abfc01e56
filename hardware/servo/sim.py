"""``--servo sim-kinematic``: a pure-software servo hand for dry runs: same interface and safety
filter, no device, no MuJoCo (``--servo sim`` is the MuJoCo hand, :mod:`hardware.servo.plant`).

Each joint tracks its command with first-order dynamics, ``dq/dt = (command − q) / τ``
(τ = ``sim.time_constant_s`` in the config), integrated exactly between calls on the given clock.
Current is a plausible stand-in: proportional to the tracking error, saturated at the goal current.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .base import ServoHand, ServoState
from .config import ServoConfig


class SimServoHand(ServoHand):
    """Simulated hand starting flat (all joints 0, clipped into the limits)."""

    def __init__(
        self,
        config: ServoConfig,
        *,
        time_constant_s: float | None = None,
        clock=time.monotonic,
        initial: np.ndarray | None = None,
    ) -> None:
        super().__init__(config)
        self.tau = float(time_constant_s or config.sim_time_constant_s)
        self._clock = clock
        q0 = np.zeros(config.num_joints) if initial is None else np.asarray(initial, dtype=np.float64)
        self._q0 = np.clip(q0, config.lower, config.upper)
        self._q = self._q0.copy()
        self._v = np.zeros(config.num_joints)
        self._t = 0.0
        self._torque = False

    def _advance(self) -> None:
        now = self._clock()
        dt = max(0.0, now - self._t)
        self._t = now
        if not self._torque or dt == 0.0:
            self._v[:] = 0.0
            return
        a = math.exp(-dt / self.tau)
        self._q = self._command + (self._q - self._command) * a
        self._v = (self._command - self._q) / self.tau  # instantaneous dq/dt

    def _connect(self) -> None:
        self._t = self._clock()
        self._command = self._q.copy()
        self._torque = True
        self.torque_enabled = True

    def _disconnect(self) -> None:
        self._advance()
        self._torque = False

    def _emergency_stop(self) -> None:
        self._advance()
        self._torque = False

    def _write_command(self, command: np.ndarray) -> np.ndarray:
        self._advance()  # the previous command acted until now
        return command

    def _read_state(self) -> ServoState:
        self._advance()
        i_max = self.config.goal_current_ma or 350.0
        err = self._command - self._q if self._torque else np.zeros_like(self._q)
        current = np.clip(err / max(self.config.max_step_rad, 1e-6) * i_max, -i_max, i_max)
        return ServoState(self._q.copy(), self._v.copy(), current, np.ones(self.num_joints, dtype=bool))

    @property
    def torque_on(self) -> bool:
        return self._torque

    def _device_stats(self) -> dict:
        return {"comm_errors": 0, "retries": 0, "dead_ids": [], "time_constant_s": self.tau}
