"""``--servo none``: a servo hand with no device and no dynamics, for dry runs and replays.

It has the full safety filter of :class:`~hardware.servo.base.ServoHand` (limits, per-step cap,
NaN rejection) and records nothing; its present position is its command (it starts at
``initial``, default the flat hand clipped into the limits), so a loop that ramps in from the
present position behaves the same as on a real hand that followed perfectly.
"""

from __future__ import annotations

import numpy as np

from .base import ServoHand, ServoState
from .config import ServoConfig


class NullServoHand(ServoHand):
    """No device: commands are filtered and kept; reads return them."""

    def __init__(self, config: ServoConfig, *, initial: np.ndarray | None = None) -> None:
        super().__init__(config)
        q0 = np.zeros(config.num_joints) if initial is None else np.asarray(initial, dtype=np.float64)
        self._q0 = np.clip(q0, config.lower, config.upper)

    def _connect(self) -> None:
        self._command = self._q0.copy()
        self.torque_enabled = True

    def _disconnect(self) -> None:
        self.torque_enabled = False

    def _emergency_stop(self) -> None:
        self.torque_enabled = False

    def _write_command(self, command: np.ndarray) -> np.ndarray:
        return command

    def _read_state(self) -> ServoState:
        zeros = np.zeros(self.num_joints)
        return ServoState(self._command.copy(), zeros, zeros.copy(), np.ones(self.num_joints, dtype=bool))

    def _device_stats(self) -> dict:
        return {"comm_errors": 0, "retries": 0, "dead_ids": []}
