"""Device emulators for tests and dry runs (no hardware needed).

* :mod:`hardware.emulators.dynamixel_bus` — a DYNAMIXEL Protocol 2.0 bus on a pseudo-terminal
  (``DynamixelBusEmulator``, ``FaultConfig``); ``gshoi emulate dynamixel`` runs it from the shell.
* :mod:`hardware.emulators.leap_ws_server` — a Leap v6 WebSocket server (``LeapWsEmulator``).
* :mod:`hardware.emulators.glove` — a LucidGloves glove on a pseudo-terminal (``GloveEmulator``).
* :mod:`hardware.emulators.runner` — run one of them until stopped (``gshoi emulate …``).
* :mod:`hardware.emulators.process` — run the bus or the Leap server in a child process
  (``EmulatorProcess``), outside the host's GIL, as real devices are: for benchmarks.

Modules are imported on use so that one emulator's optional dependencies never burden another.
"""

__all__ = ["DynamixelBusEmulator", "FaultConfig"]


def __getattr__(name: str):
    if name in ("DynamixelBusEmulator", "FaultConfig"):
        from . import dynamixel_bus

        return getattr(dynamixel_bus, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
