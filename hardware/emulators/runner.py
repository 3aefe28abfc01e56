"""Run a device emulator until stopped: ``gshoi emulate dynamixel|leap|glove`` without the argparse.

Each ``run_*`` function starts one emulator, tells where to connect (through ``emit``, by default
lines on stdout: the first line of ``run_dynamixel`` is the port alone, for scripts), waits
``seconds`` (``None``: until Ctrl-C) and returns the emulator's statistics. The emulator modules
are imported on use so that one emulator's optional dependencies never burden another.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gshoi.errors import GshoiError


def _print(line: str) -> None:
    print(line, flush=True)


Emit = Callable[[str], None]


def wait_until_stopped(
    seconds: float | None, tick: Callable[[], None] | None = None, poll: float = 0.05
) -> None:
    """Sleep ``seconds`` (``None``: until Ctrl-C; ≤ 0: not at all), calling ``tick`` every ``poll`` s.

    Ctrl-C (KeyboardInterrupt) ends the wait quietly: it is how an emulator is stopped by hand.
    """
    end = None if seconds is None else time.monotonic() + seconds
    try:
        while end is None or time.monotonic() < end:
            time.sleep(poll if end is None else max(0.0, min(poll, end - time.monotonic())))
            if tick is not None:
                tick()
    except KeyboardInterrupt:
        pass


def run_dynamixel(
    ids: str = "0-15",
    *,
    model: str = "XC330-M288",
    baudrate: int = 4_000_000,
    faults: str = "",
    seed: int = 0,
    time_constant_s: float = 0.05,
    return_delay_time: int = 250,
    seconds: float | None = None,
    emit: Emit = _print,
) -> dict[str, Any]:
    """A DYNAMIXEL bus on a pseudo-terminal (see :class:`~hardware.emulators.dynamixel_bus.
    DynamixelBusEmulator`); ``ids`` like ``"0-15"`` or ``"1,3,5-7"``, ``faults`` like
    ``"drop=0.05,dead=3:7"``. Emits the port, then a hint; returns the emulator's stats."""
    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator, FaultConfig, parse_ids
    from hardware.servo import xseries as X

    try:
        X.find_model(model)
    except KeyError as exc:
        raise GshoiError(str(exc)) from exc
    emu = DynamixelBusEmulator(
        parse_ids(ids),
        model=model,
        baudrate=baudrate,
        faults=FaultConfig.parse(faults, seed),
        time_constant_s=time_constant_s,
        return_delay_time=return_delay_time,
        record=False,
    )
    with emu:
        emit(emu.port)
        emit(
            f"# {len(emu.ids)} x {emu.model.name} (IDs {ids}) at {baudrate} baud on {emu.port}; "
            f"try: gshoi servo scan --port {emu.port}   (Ctrl-C to stop)"
        )
        wait_until_stopped(seconds, poll=0.1)
        return emu.stats()


def run_leap(
    track: str | Path | None = None,
    *,
    port: int = 6437,
    fps: float = 110.0,
    side: str = "right",
    two_hands: bool = False,
    seed: int = 0,
    garbage_every: int = 0,
    drop_every: int = 0,
    seconds: float | None = None,
    emit: Emit = _print,
) -> dict[str, Any]:
    """A Leap v6 WebSocket server on 127.0.0.1 serving ``track`` (default: seeded synthetic motion).

    Emits the URL and the ``--tracker`` spec to connect with; returns the server's stats (without
    the log of client messages)."""
    from hardware.emulators.leap_ws_server import LeapWsEmulator

    emu = LeapWsEmulator(
        track,
        port=port,
        fps=fps,
        side=side,
        two_hands=two_hands,
        seed=seed,
        garbage_every=garbage_every,
        drop_every=drop_every,
    )
    with emu:
        emit(f"Leap v6 WebSocket emulator listening on {emu.url}")
        emit(f"connect with: --tracker leap-ws:{emu.url}")
        wait_until_stopped(seconds)
        return {k: v for k, v in emu.stats.items() if k != "client_messages"}


def run_glove(
    *,
    esp32: bool = False,
    legacy: bool = False,
    rate: float = 100.0,
    period: float = 2.0,
    seed: int = 0,
    garbage_every: int = 0,
    truncate_every: int = 0,
    out_of_range_every: int = 0,
    seconds: float | None = None,
    emit: Emit = _print,
) -> dict[str, Any]:
    """A LucidGloves glove on a pseudo-terminal whose fingers open and close every ``period`` s.

    Emits the ``--tracker`` spec to connect with and every force-feedback command the host sends;
    returns the glove's stats."""
    from hardware.emulators.glove import GloveEmulator, sine_script

    emu = GloveEmulator(
        sine_script(period),
        esp32=esp32,
        rate=rate,
        encoding="legacy" if legacy else "alpha",
        garbage_every=garbage_every,
        truncate_every=truncate_every,
        out_of_range_every=out_of_range_every,
        seed=seed,
    )
    with emu:
        board = "ESP32, 0-4095" if esp32 else "AVR, 0-1023"
        emit(f"LucidGloves emulator ({board}) on serial port {emu.port}")
        emit(f"connect with: --tracker {emu.spec}")
        seen = 0

        def report_force_feedback() -> None:
            nonlocal seen
            while seen < len(emu.force_feedback):
                emit(f"force feedback received: {emu.force_feedback[seen]}")
                seen += 1

        wait_until_stopped(seconds, report_force_feedback)
    return dict(emu.stats)
