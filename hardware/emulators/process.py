"""Run a device emulator in a child process, as the real device would be: outside the host's GIL.

An emulator started in the host's own process (a thread) competes with the host's threads for
Python's interpreter lock: every packet the bus emulator parses, every JSON frame the Leap server
encodes, delays the host's control thread — by up to the interpreter's 5 ms switch interval each
time — which no real servo or tracker does. Benchmarks of the host should therefore run emulators
here::

    with EmulatorProcess("dynamixel", ids=[0, 1], return_delay_time=0) as bus:
        hand = DynamixelServoHand(config, port=bus.address)
        ...
    bus.result  # the emulator's stats (and the wire safety report, with ``monitor_config``)

The child is started with the ``spawn`` method (a fresh interpreter: no threads or locks inherited
from the host), reports the emulator's address (a pty path, a ``ws://`` URL) through a pipe, runs
until :meth:`EmulatorProcess.stop` and sends back its statistics.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
from typing import Any

from hardware.errors import DeviceError

log = logging.getLogger(__name__)

KINDS = ("dynamixel", "leap")


def _open_emulator(kind: str, options: dict[str, Any]):
    """The emulator object of ``kind`` (not yet started) and, for a bus, its wire monitor config."""
    if kind == "dynamixel":
        from hardware.emulators.dynamixel_bus import DynamixelBusEmulator

        opts = dict(options)
        monitor = opts.pop("monitor_config", None)
        return DynamixelBusEmulator(**opts), monitor
    if kind == "leap":
        from hardware.emulators.leap_ws_server import LeapWsEmulator

        return LeapWsEmulator(**options), None
    raise ValueError(f"unknown emulator kind {kind!r}; use one of {KINDS}")


def _child(kind: str, options: dict[str, Any], conn) -> None:
    """The child's body: start, report the address, wait for the stop message, report stats."""
    try:
        emu, monitor_path = _open_emulator(kind, options)
        with emu:
            monitor = None
            if monitor_path is not None:
                from hardware.emulators.faults.servo import WireSafetyMonitor
                from hardware.servo.config import load_servo_config

                monitor = WireSafetyMonitor(load_servo_config(monitor_path), emu)
            conn.send(("ready", emu.port if kind == "dynamixel" else emu.url))
            conn.recv()  # the stop message (or EOFError when the host died)
            stats = emu.stats() if kind == "dynamixel" else dict(emu.stats)
        stats.pop("client_messages", None)
        out: dict[str, Any] = {"stats": stats}
        if monitor is not None:
            out["wire_safety"] = monitor.report()
        conn.send(("done", out))
    except EOFError:
        return
    except BaseException as exc:  # report it to the host rather than dying silently
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
        except (BrokenPipeError, OSError):
            pass


class EmulatorProcess:
    """One emulator (``"dynamixel"`` or ``"leap"``) in a spawned child process.

    Args:
        kind: which emulator.
        start_timeout: seconds to wait for the child to report its address.
        **options: the emulator's constructor arguments (picklable); for ``"dynamixel"`` also
            ``monitor_config``: a servo config path whose limits and step cap a
            :class:`~hardware.emulators.faults.servo.WireSafetyMonitor` checks every received
            write against (its report comes back in :attr:`result` as ``wire_safety``).
    """

    def __init__(self, kind: str, *, start_timeout: float = 60.0, **options: Any) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown emulator kind {kind!r}; use one of {KINDS}")
        self.kind = kind
        self.options = options
        self.start_timeout = float(start_timeout)
        self.address: str | None = None
        self.result: dict[str, Any] | None = None
        self._proc: mp.process.BaseProcess | None = None
        self._conn = None

    def start(self) -> EmulatorProcess:
        """Start the child and wait for its address (:attr:`address`)."""
        ctx = mp.get_context("spawn")
        host, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_child, args=(self.kind, self.options, child), name=f"{self.kind}-emulator", daemon=True
        )
        self._proc.start()
        child.close()
        self._conn = host
        if not host.poll(self.start_timeout):
            self._kill()
            raise DeviceError(f"the {self.kind} emulator process did not start in {self.start_timeout:.0f} s")
        try:
            what, value = host.recv()
        except EOFError:
            what, value = "error", f"exit code {self._proc.exitcode}"
        if what != "ready":
            self._kill()
            raise DeviceError(f"the {self.kind} emulator process failed: {value}")
        self.address = value
        return self

    def stop(self, timeout: float = 10.0) -> dict[str, Any] | None:
        """Stop the child; returns (and keeps in :attr:`result`) its statistics."""
        if self._proc is None:
            return self.result
        try:
            self._conn.send("stop")
            if self._conn.poll(timeout):
                what, value = self._conn.recv()
                if what == "done":
                    self.result = value
                else:
                    log.error("%s emulator process: %s", self.kind, value)
        except (BrokenPipeError, EOFError, OSError) as exc:
            log.error("%s emulator process ended early: %r", self.kind, exc)
        finally:
            self._proc.join(timeout)
            self._kill()
        return self.result

    def _kill(self) -> None:
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(5)
            self._proc = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
