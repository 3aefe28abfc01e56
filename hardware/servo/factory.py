"""Servo hands from spec strings: ``dynamixel:PORT[@BAUD]``, ``dynamixel``, ``sim``, ``sim-kinematic``
or ``none``.

Kept apart from :mod:`hardware.servo.base` so that the interface never imports a driver; the
drivers are imported here, when a spec names them. ``sim`` is the MuJoCo LEAP hand: its plant
comes from the ``sim`` layer, which the hardware layer never imports, so the caller (the CLI)
passes ``make_plant``; ``sim-kinematic`` is the first-order software servo (no MuJoCo).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from gshoi.errors import GshoiError

from .base import ServoHand
from .config import ServoConfig, load_servo_config

#: ``sim``: the MuJoCo LEAP hand (a plant from ``sim``); ``sim-kinematic``: first-order dynamics.
SIM_KINDS = ("sim", "sim-kinematic")


def parse_servo_spec(spec: str) -> tuple[str, str, int | None]:
    """``"dynamixel:/dev/ttyUSB0@1000000"`` → ``("dynamixel", "/dev/ttyUSB0", 1000000)``.

    The port is ``""`` and the baud rate ``None`` where the spec leaves them out (the config's
    port and baud rate apply). Raises :class:`GshoiError` for an unknown kind or a bad baud rate.
    """
    kind, _, rest = spec.partition(":")
    if kind in SIM_KINDS + ("none",):
        return kind, "", None
    if kind == "dynamixel":
        port, _, baud = rest.rpartition("@") if "@" in rest else (rest, "", "")
        try:
            return kind, port, int(baud) if baud else None
        except ValueError as exc:
            raise GshoiError(f"servo spec {spec!r}: baud rate {baud!r} is not a number") from exc
    raise GshoiError(
        f"unknown servo spec {spec!r}; use 'dynamixel:PORT', 'dynamixel:PORT@BAUD', 'sim', "
        "'sim-kinematic' or 'none'"
    )


def open_servo(
    spec: str,
    config_path: str | Path | ServoConfig,
    *,
    make_plant: Callable[[ServoConfig], object] | None = None,
) -> ServoHand:
    """A servo hand (not yet connected) from a spec and a hand config (YAML path or loaded config).

    ``dynamixel:PORT[@BAUD]``, ``dynamixel`` (port from the config), ``sim`` (the MuJoCo hand:
    ``make_plant(config)`` builds its plant, see :mod:`hardware.servo.plant`), ``sim-kinematic``
    (first-order dynamics, :mod:`hardware.servo.sim`) or ``none`` (no device: the safety filter
    alone, see :mod:`hardware.servo.null`). Use the result as a context manager:
    ``with open_servo("sim-kinematic", "configs/leap_hand.yaml") as hand: hand.send(q)``.
    """
    config = config_path if isinstance(config_path, ServoConfig) else load_servo_config(config_path)
    kind, port, baudrate = parse_servo_spec(spec)
    if kind == "sim":
        if make_plant is None:
            raise GshoiError(
                "servo spec 'sim' (the MuJoCo LEAP hand) is built by the gshoi command, which injects "
                "the simulation; in library code pass make_plant=, or use 'sim-kinematic'"
            )
        from .plant import PlantServoHand

        return PlantServoHand(config, make_plant(config))
    if kind == "sim-kinematic":
        from .sim import SimServoHand

        return SimServoHand(config)
    if kind == "none":
        from .null import NullServoHand

        return NullServoHand(config)
    from .dynamixel import DynamixelServoHand

    port = port or config.port
    if not port:
        raise GshoiError(
            f"servo spec {spec!r} names no port and {config.source} has no 'port'; "
            "use dynamixel:/dev/ttyUSB0 (find it with `gshoi servo scan`)"
        )
    return DynamixelServoHand(config, port=port, baudrate=baudrate)
