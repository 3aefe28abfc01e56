"""Servo robot hands: one interface (:class:`ServoHand`), a DYNAMIXEL driver and a software hand.

``open_servo("dynamixel:/dev/ttyUSB0", "configs/leap_hand.yaml")`` or ``open_servo("sim-kinematic", …)``
(``sim``, the MuJoCo hand, needs the plant the CLI injects: :mod:`hardware.servo.plant`);
the DYNAMIXEL driver needs ``pip install 'gshoi[hardware]'`` (dynamixel-sdk, pyserial). Device
failures raise :class:`hardware.errors.DeviceError`.
"""

from .base import ServoHand, ServoState
from .config import ConfigError, JointConfig, ServoConfig, load_servo_config
from .factory import open_servo

__all__ = [
    "ConfigError",
    "JointConfig",
    "ServoConfig",
    "ServoHand",
    "ServoState",
    "load_servo_config",
    "open_servo",
]
