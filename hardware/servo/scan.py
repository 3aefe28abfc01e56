"""Find the DYNAMIXEL servos on a bus (``gshoi servo scan``) through the unmodified dynamixel-sdk.

Used before a hand config exists: it reports every ID, model, firmware and mode that answers,
so the config's ``joints`` and ``baudrate`` can be written from what is really on the bus.
"""

from __future__ import annotations

import time

import hardware.servo.xseries as X
from gshoi.errors import require
from hardware.errors import DeviceError


def scan_bus(
    port: str, baudrate: int = 4_000_000, *, individual: bool = False, progress: bool = False
) -> dict:
    """Find the servos on a bus: one broadcast PING (about 0.8 s), or ``individual`` pings of IDs 0–252
    (about 35 ms per silent ID). Returns ``{"servos": [{id, model, model_number, firmware, …}], …}``."""
    sdk = require("dynamixel_sdk", "hardware")
    ph, pk = sdk.PortHandler(port), sdk.PacketHandler(2.0)
    try:
        ok = ph.openPort() and ph.setBaudRate(baudrate)
    except Exception as exc:
        raise DeviceError(
            f"cannot open {port}: {exc}; check the path, cable and permissions ('dialout' group)"
        ) from exc
    if not ok:
        raise DeviceError(f"cannot open {port} at {baudrate} baud (use one of {sorted(X.BAUD_TO_CODE)})")
    found: dict[int, tuple[int, int]] = {}
    note = ""
    t0 = time.perf_counter()
    try:
        if not individual:
            data, comm = pk.broadcastPing(ph)
            found = {int(i): (int(m), int(fw)) for i, (m, fw) in data.items()}
            if comm != sdk.COMM_SUCCESS and not found:
                note = f"no answer to the broadcast ping ({pk.getTxRxResult(comm)})"
            elif comm != sdk.COMM_SUCCESS:
                note = f"broadcast ping: {pk.getTxRxResult(comm)}; replies may be missing (try --individual)"
        else:
            from tqdm import tqdm

            for i in tqdm(range(X.MAX_ID + 1), desc="ping", disable=not progress, unit="id"):
                model, comm, _ = pk.ping(ph, i)
                if comm == sdk.COMM_SUCCESS:
                    fw, c2, _ = pk.read1ByteTxRx(ph, i, X.ADDR["firmware_version"])
                    found[i] = (int(model), int(fw) if c2 == sdk.COMM_SUCCESS else -1)
        servos = []
        for i, (model, fw) in sorted(found.items()):
            row = {"id": i, "model": X.model_name(model), "model_number": model, "firmware": fw}
            for name in ("operating_mode", "torque_enable", "present_position"):
                f = X.FIELDS[name]
                data, comm, _ = pk.readTxRx(ph, i, f.address, f.size)
                value = int.from_bytes(bytes(data), "little") if comm == sdk.COMM_SUCCESS else None
                row[name] = X.to_signed(value, f.size) if value is not None and f.signed else value
            servos.append(row)
    finally:
        ph.closePort()
    out = {
        "port": port,
        "baudrate": baudrate,
        "method": "individual" if individual else "broadcast",
        "servos": servos,
    }
    out["seconds"] = round(time.perf_counter() - t0, 3)
    if note:
        out["note"] = note
    return out
