"""A stateful DYNAMIXEL Protocol 2.0 bus on a pseudo-terminal, for tests and dry runs.

The unmodified dynamixel-sdk opens the pty's slave path with ``serial.Serial`` like a USB adapter.
A thread reads the master side, parses packets (header search, length, CRC-16, byte stuffing) and
answers as X-series servos would, each with its own control table: PING (also broadcast), READ,
WRITE, REG WRITE/ACTION, REBOOT, SYNC READ/WRITE, BULK READ/WRITE, FAST SYNC READ and FAST BULK
READ. EEPROM writes need torque off, read-only and undefined addresses give an access error,
out-of-range values a range/limit error, a packet with a bad CRC a CRC-error status. Servos only hear
the host when its baud rate (read from the pty's termios) matches their Baud Rate(8); Return Delay
Time(9) and Status Return Level(68) are honoured.

Present position follows Goal Position with first-order dynamics (time constant ``time_constant_s``)
while torque is on. Faults (seeded): dropped replies, corrupted CRCs, dead IDs, added latency,
garbage bytes, late replies (sent after the host's timeout, into its next transaction). Write
observers (:meth:`DynamixelBusEmulator.observe_writes`) see every write a servo received from the
wire — accepted or refused — with its torque state and shaft position before it: what safety
checks need, rather than what the host meant to send. The pty has no bit
timing: throughput here is not that of a real 4 Mbaud bus.
From the shell: ``gshoi emulate dynamixel`` (:func:`hardware.emulators.runner.run_dynamixel`).
"""

from __future__ import annotations

import logging
import math
import os
import random
import select
import termios
import threading
import time
import tty
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

from gshoi.errors import GshoiError
from hardware.servo import protocol2 as P
from hardware.servo import xseries as X

log = logging.getLogger(__name__)

_TERMIOS_BAUD = {getattr(termios, f"B{b}"): b for b in X.BAUD_CODES.values() if hasattr(termios, f"B{b}")}
_FIELD_AT: list[str | None] = [None] * X.TABLE_SIZE  # which field each byte belongs to
for _name, _f in X.FIELDS.items():
    for _a in range(_f.address, _f.address + _f.size):
        _FIELD_AT[_a] = _name


@dataclass
class FaultConfig:
    """Fault injection. Probabilities are per status packet; the RNG is seeded."""

    drop_rate: float = 0.0
    crc_error_rate: float = 0.0
    dead_ids: set[int] = field(default_factory=set)
    latency_s: float = 0.0
    jitter_s: float = 0.0
    garbage_rate: float = 0.0  # probability of 1–8 noise bytes before a status packet
    late_rate: float = 0.0  # probability that a reply comes late_s later, after the host gave up
    late_s: float = 0.04  # (the SDK waits ~34 ms): it lands in the host's next transaction
    seed: int = 0

    @classmethod
    def parse(cls, text: str, seed: int = 0) -> FaultConfig:
        """``drop=0.05,crc=0.01,dead=3:7,latency_ms=2,jitter_ms=1,garbage=0.01,late=0.01,late_ms=40,
        seed=1``."""
        out = cls(seed=seed)
        for item in filter(None, (s.strip() for s in (text or "").split(","))):
            key, _, value = item.partition("=")
            try:
                if key == "drop":
                    out.drop_rate = float(value)
                elif key == "crc":
                    out.crc_error_rate = float(value)
                elif key == "dead":
                    out.dead_ids = {int(v) for v in value.replace("+", ":").split(":") if v}
                elif key == "latency_ms":
                    out.latency_s = float(value) / 1e3
                elif key == "jitter_ms":
                    out.jitter_s = float(value) / 1e3
                elif key == "garbage":
                    out.garbage_rate = float(value)
                elif key == "late":
                    out.late_rate = float(value)
                elif key == "late_ms":
                    out.late_s = float(value) / 1e3
                elif key == "seed":
                    out.seed = int(value)
                else:
                    raise KeyError(key)
            except (KeyError, ValueError) as exc:
                raise GshoiError(
                    f"--faults: cannot read {item!r}; use drop=P,crc=P,dead=ID:ID,latency_ms=MS,jitter_ms=MS,"
                    "garbage=P,late=P,late_ms=MS,seed=N"
                ) from exc
        for name in ("drop_rate", "crc_error_rate", "garbage_rate", "late_rate"):
            if not 0.0 <= getattr(out, name) <= 1.0:
                raise GshoiError(f"--faults: {name} must be a probability in [0, 1]")
        return out


@dataclass(frozen=True)
class WireWrite:
    """One write as a servo received it (see :meth:`DynamixelBusEmulator.observe_writes`)."""

    time: float
    id: int
    address: int
    data: bytes
    error: int  # 0: accepted; else the status error number (the write was refused)
    torque_before: int  # Torque Enable(64) before the write
    position_before: float  # true shaft position (ticks) before the write

    def field(self, address: int, size: int) -> int | None:
        """The unsigned value written to ``address``…``address + size − 1``, if this write covers it."""
        k = address - self.address
        if k < 0 or k + size > len(self.data):
            return None
        return int.from_bytes(self.data[k : k + size], "little")


def parse_ids(text: str) -> list[int]:
    """``0-15`` or ``1,2,5-7`` → sorted IDs."""
    ids: set[int] = set()
    for part in filter(None, (s.strip() for s in text.split(","))):
        a, _, b = part.partition("-")
        try:
            lo, hi = int(a), int(b or a)
        except ValueError as exc:
            raise GshoiError(f"--ids: cannot read {part!r}; use e.g. 0-15 or 1,3,5-7") from exc
        if not (0 <= lo <= hi <= X.MAX_ID):
            raise GshoiError(f"--ids: {part!r} is outside 0…{X.MAX_ID}")
        ids.update(range(lo, hi + 1))
    return sorted(ids)


class EmulatedServo:
    """One X-series servo: a control table plus first-order position dynamics."""

    def __init__(self, dxl_id: int, model: X.Model, baud_code: int, tau: float, now: float, rdt: int) -> None:
        self.model, self.tau, self.t, self.t0 = model, tau, now, now
        self.table = bytearray(X.TABLE_SIZE)
        self.pos = float(X.CENTER_TICKS)  # true shaft position, ticks
        self.vel = 0.0  # ticks/s
        self.registered: tuple[int, bytes] | None = None
        defaults = {
            "model_number": model.number, "firmware_version": model.firmware, "id": dxl_id,
            "baud_rate": baud_code, "return_delay_time": rdt, "operating_mode": 3, "secondary_id": 255,
            "protocol_type": 2, "moving_threshold": 10, "temperature_limit": 70, "max_voltage_limit": 140,
            "min_voltage_limit": 35, "pwm_limit": 885, "current_limit": model.current_limit,
            "velocity_limit": 350, "max_position_limit": 4095, "shutdown": 52, "status_return_level": 2,
            "goal_pwm": 885, "goal_current": model.current_limit, "goal_position": X.CENTER_TICKS,
            "present_input_voltage": model.voltage, "present_temperature": 30, **dict(model.defaults),
        }  # fmt: skip
        for name, v in defaults.items():
            self.set(name, v)

    @property
    def id(self) -> int:
        return self.table[7]

    def get(self, name: str) -> int:
        f = X.FIELDS[name]
        v = int.from_bytes(self.table[f.address : f.address + f.size], "little")
        return X.to_signed(v, f.size) if f.signed else v

    def set(self, name: str, value: int) -> None:
        f = X.FIELDS[name]
        self.table[f.address : f.address + f.size] = P.le_bytes(value, f.size)

    @property
    def alert(self) -> int:
        return P.ERR_ALERT if self.table[70] else 0

    def update(self, now: float) -> None:
        """Integrate the dynamics to ``now`` and refresh the present-value registers."""
        dt, self.t = now - self.t, max(now, self.t)
        torque, mode = self.table[64], self.table[11]
        if dt > 0:
            if torque and mode in (3, 4, 5):
                goal = self.get("goal_position")
                self.pos = goal + (self.pos - goal) * math.exp(-dt / self.tau)
                self.vel = (goal - self.pos) / self.tau  # instantaneous dq/dt of the first-order law
            elif torque and mode == 1:
                self.vel = self.get("goal_velocity") * X.VELOCITY_UNIT_RPM * X.TICKS_PER_TURN / 60.0
                self.pos += self.vel * dt
            else:
                self.vel = 0.0
        cur = 0
        if torque and mode in (3, 4, 5):
            err = self.get("goal_position") - self.pos
            cur = self.get("position_p_gain") * err / 100.0 / self.model.current_unit_ma
            lim = abs(self.get("goal_current")) if mode == 5 else self.get("current_limit")
            cur = max(-lim, min(lim, cur))
        vel_raw = round(self.vel * 60.0 / X.TICKS_PER_TURN / X.VELOCITY_UNIT_RPM)
        self.set("present_current", round(cur))
        self.set("present_velocity", vel_raw)
        self.set("present_position", round(self.pos))
        self.set("realtime_tick", int((now - self.t0) * 1000) % 32768)
        self.set("moving", int(abs(vel_raw) > self.get("moving_threshold")))
        self.set("position_trajectory", self.get("goal_position"))

    def read(self, addr: int, n: int, now: float) -> tuple[int, bytes]:
        if addr < 0 or n <= 0 or addr + n > X.TABLE_SIZE:
            return P.ERR_ACCESS, b""
        self.update(now)
        return 0, bytes(self.table[addr : addr + n])

    def _check(self, name: str, v: int) -> int:
        """Error number for writing ``v`` to ``name`` (0 if fine)."""
        rng = {
            "id": (0, X.MAX_ID), "baud_rate": (0, self.model.max_baud_code), "return_delay_time": (0, 254),
            "torque_enable": (0, 1), "led": (0, 1), "status_return_level": (0, 2), "drive_mode": (0, 13),
            "max_position_limit": (0, 4095), "min_position_limit": (0, 4095), "velocity_limit": (0, 2047),
            "profile_velocity": (0, 32767), "profile_acceleration": (0, 32767), "bus_watchdog": (0, 127),
            "current_limit": (0, self.model.current_limit), "pwm_limit": (0, 885),
            "moving_threshold": (0, 1023),
        }  # fmt: skip
        if name in rng:
            return 0 if rng[name][0] <= v <= rng[name][1] else P.ERR_DATA_RANGE
        if name.endswith("_gain"):
            return 0 if 0 <= v <= 16383 else P.ERR_DATA_RANGE
        if name == "operating_mode":
            return 0 if v in X.OPERATING_MODES else P.ERR_DATA_RANGE
        if name == "goal_current":
            return 0 if abs(v) <= self.get("current_limit") else P.ERR_DATA_LIMIT
        if name == "goal_velocity":
            return 0 if abs(v) <= self.get("velocity_limit") else P.ERR_DATA_LIMIT
        if name == "goal_pwm":
            return 0 if abs(v) <= self.get("pwm_limit") else P.ERR_DATA_LIMIT
        if name == "goal_position":
            if self.table[11] == 3:
                ok = self.get("min_position_limit") <= v <= self.get("max_position_limit")
            else:
                ok = abs(v) <= 1_048_575
            return 0 if ok else P.ERR_DATA_LIMIT
        return 0

    def write(self, addr: int, data: bytes, now: float) -> tuple[int, list[str]]:
        """Apply a write; returns (error number, names of the fields written)."""
        end = addr + len(data)
        if not data or addr < 0 or end > X.TABLE_SIZE:
            return P.ERR_ACCESS, []
        names = _FIELD_AT[addr:end]
        if None in names:
            return P.ERR_ACCESS, []
        touched = [(n, X.FIELDS[n]) for n in dict.fromkeys(names)]  # type: ignore[index]
        torque = self.table[64]
        new = bytearray(self.table)
        new[addr:end] = data
        for name, f in touched:
            if f.access == "R" or (f.eeprom and torque):
                return P.ERR_ACCESS, []
            v = int.from_bytes(new[f.address : f.address + f.size], "little")
            err = self._check(name, X.to_signed(v, f.size) if f.signed else v)
            if err:
                return err, []
        self.update(now)  # the old goal acted until now
        self.table[addr:end] = data
        if self.table[64] == 0:
            self.vel = 0.0
        return 0, [n for n, _ in touched]

    def reboot(self, now: float) -> None:
        """RAM back to power-on values (torque off), EEPROM kept."""
        keep, pos, t0 = bytes(self.table[:64]), self.pos, self.t0
        self.__init__(self.id, self.model, self.table[8], self.tau, now, self.table[9])  # type: ignore[misc]
        self.table[:64], self.pos, self.t0 = keep, pos, t0
        self.set("goal_position", round(pos))
        self.update(now)


class DynamixelBusEmulator:
    """Servos on a pseudo-terminal. Use as a context manager; connect the SDK to :attr:`port`."""

    def __init__(
        self,
        ids=range(16),
        *,
        model: str = "XC330-M288",
        baudrate: int = 4_000_000,
        faults: FaultConfig | None = None,
        time_constant_s: float = 0.05,
        return_delay_time: int = 250,
        check_baud: bool = True,
        record: bool = True,
    ) -> None:
        if baudrate not in X.BAUD_TO_CODE:
            raise GshoiError(
                f"baud rate {baudrate} is not a DYNAMIXEL baud rate; use one of {sorted(X.BAUD_TO_CODE)}"
            )
        self.model = X.find_model(model)
        now = time.monotonic()
        code = X.BAUD_TO_CODE[baudrate]
        self._servos = {
            i: EmulatedServo(i, self.model, code, time_constant_s, now, return_delay_time) for i in ids
        }
        self.faults = faults or FaultConfig()
        self._rng = random.Random(self.faults.seed)
        self.check_baud = check_baud
        self.record = record
        self._lock = threading.RLock()
        self._wlock = threading.Lock()
        self._parser = P.PacketParser()
        self.write_log: list[tuple[float, int, str, int]] = []  # (time, id, field, value)
        self._goals: dict[int, list[int]] = defaultdict(list)
        self._observers: list[Callable[[WireWrite], None]] = []
        self.counts: dict[str, int] = defaultdict(int)
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    # --- lifecycle -------------------------------------------------------------------------
    def start(self) -> DynamixelBusEmulator:
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name="dxl-bus-emulator", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> DynamixelBusEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- inspection and control (thread-safe) ---------------------------------------------------
    def servo(self, dxl_id: int) -> EmulatedServo:
        return self._servos[dxl_id]

    @property
    def ids(self) -> list[int]:
        with self._lock:
            return sorted(self._servos)

    def get(self, dxl_id: int, name: str) -> int:
        with self._lock:
            s = self._servos[dxl_id]
            s.update(time.monotonic())
            return s.get(name)

    def set_position(self, dxl_id: int, ticks: float) -> None:
        """Move a shaft by hand (e.g. the hand was pushed while unpowered)."""
        with self._lock:
            s = self._servos[dxl_id]
            s.update(time.monotonic())
            s.pos = float(ticks)
            s.update(time.monotonic())

    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        with self._lock:
            self._servos[dxl_id].table[70] = bits & 0xFF

    def kill(self, dxl_id: int) -> None:
        with self._lock:
            self.faults.dead_ids.add(dxl_id)

    def revive(self, dxl_id: int) -> None:
        with self._lock:
            self.faults.dead_ids.discard(dxl_id)

    def goal_history(self, dxl_id: int) -> list[int]:
        """Every Goal Position value this servo accepted, in order."""
        with self._lock:
            return list(self._goals[dxl_id])

    def observe_writes(self, fn: Callable[[WireWrite], None]) -> None:
        """Call ``fn(WireWrite)`` for every write a servo receives (WRITE, SYNC/BULK WRITE, ACTION),
        on the emulator's thread, under its lock; ``fn`` must be quick and must not raise."""
        with self._lock:
            self._observers.append(fn)

    def clear_logs(self) -> None:
        with self._lock:
            self.write_log.clear()
            self._goals.clear()

    def stats(self) -> dict:
        with self._lock:
            return {
                **self.counts,
                "rx_crc_errors": self._parser.crc_errors,
                "garbage_bytes": self._parser.garbage_bytes,
            }

    # --- protocol ----------------------------------------------------------------------------
    def _host_baud(self) -> int | None:
        try:
            return _TERMIOS_BAUD.get(termios.tcgetattr(self._slave)[4])
        except termios.error:
            return None

    def _listening(self, host_baud: int | None) -> list[EmulatedServo]:
        dead = self.faults.dead_ids
        return [
            s
            for i, s in sorted(self._servos.items())
            if i not in dead and (host_baud is None or X.BAUD_CODES.get(s.table[8]) == host_baud)
        ]

    def _status(self, s: EmulatedServo, error: int = 0, params: bytes = b"") -> tuple[EmulatedServo, bytes]:
        return s, P.build_status(s.id, error | s.alert, params)

    def _do_write(self, s: EmulatedServo, addr: int, data: bytes, now: float) -> int:
        old_id = s.id
        if self._observers:
            s.update(now)
            torque, pos = s.table[64], s.pos
        err, names = s.write(addr, data, now)
        for fn in self._observers:
            fn(WireWrite(now, old_id, addr, bytes(data), err, torque, pos))
        if not err:
            for name in names:
                v = s.get(name)
                if self.record:
                    self.write_log.append((now, old_id, name, v))
                if name == "goal_position" and self.record:
                    self._goals[old_id].append(v)
            if s.id != old_id:  # ID changed: re-key the bus
                self._servos.pop(old_id)
                self._servos[s.id] = s
        return err

    def process(self, data: bytes, now: float | None = None) -> list[tuple[EmulatedServo | None, bytes]]:
        """Feed host bytes; return the status packets the servos would send (before faults)."""
        replies: list[tuple[EmulatedServo | None, bytes]] = []
        host_baud = self._host_baud() if self.check_baud else None
        with self._lock:
            for pkt in self._parser.feed(data):
                self.counts["packets"] += 1
                replies.extend(self._handle(pkt, time.monotonic() if now is None else now, host_baud))
        return replies

    def _handle(self, pkt: P.Packet, now: float, host_baud: int | None) -> list:
        servos = {s.id: s for s in self._listening(host_baud)}
        bcast = pkt.id == X.BROADCAST_ID
        targets = list(servos.values()) if bcast else [servos[pkt.id]] if pkt.id in servos else []
        if not pkt.crc_ok:
            return [self._status(s, P.ERR_CRC) for s in targets] if not bcast else []
        inst, p = pkt.instruction, pkt.params
        self.counts[f"inst_{inst:#04x}"] += 1
        out: list = []
        if inst == P.INST_PING:
            return [self._status(s, 0, P.u16(s.model.number) + bytes([s.model.firmware])) for s in targets]
        if inst in (P.INST_READ, P.INST_WRITE, P.INST_REG_WRITE) and len(p) < (
            4 if inst == P.INST_READ else 3
        ):
            return [self._status(s, P.ERR_DATA_LENGTH) for s in targets if not bcast]
        if inst == P.INST_READ:
            for s in targets if not bcast else []:
                addr, n = p[0] | p[1] << 8, p[2] | p[3] << 8
                err, d = s.read(addr, n, now)
                if s.table[68] >= 1:
                    out.append(self._status(s, err, d))
            return out
        if inst in (P.INST_WRITE, P.INST_REG_WRITE, P.INST_ACTION, P.INST_REBOOT):
            for s in targets:
                err, addressed = 0, s.id  # an ID change answers from the old ID
                if inst == P.INST_WRITE:
                    err = self._do_write(s, p[0] | p[1] << 8, bytes(p[2:]), now)
                elif inst == P.INST_REG_WRITE:
                    s.registered = (p[0] | p[1] << 8, bytes(p[2:]))
                    s.table[69] = 1
                elif inst == P.INST_ACTION and s.registered is not None:
                    err = self._do_write(s, *s.registered, now)
                    s.registered, s.table[69] = None, 0
                if not bcast and s.table[68] == 2:
                    out.append((s, P.build_status(addressed, err | s.alert)))
                if inst == P.INST_REBOOT:
                    s.reboot(now)
            return out
        if inst in (P.INST_SYNC_WRITE, P.INST_BULK_WRITE):
            for dxl_id, addr, chunk in self._blocks(inst, p):
                if dxl_id in servos:
                    self._do_write(servos[dxl_id], addr, chunk, now)
            return []
        if inst in (P.INST_SYNC_READ, P.INST_BULK_READ, P.INST_FAST_SYNC_READ, P.INST_FAST_BULK_READ):
            if not bcast:
                return []
            reqs = list(self._blocks(inst, p))
            if inst in (P.INST_FAST_SYNC_READ, P.INST_FAST_BULK_READ):
                return [(None, self._fast_reply(reqs, servos, now))]
            for dxl_id, addr, n in reqs:
                s = servos.get(dxl_id)
                if s is not None and s.table[68] >= 1:
                    err, d = s.read(addr, n, now)
                    out.append(self._status(s, err, d))
            return out
        return [self._status(s, P.ERR_INSTRUCTION) for s in targets if not bcast]

    @staticmethod
    def _blocks(inst: int, p: bytes):
        """(id, address, length-or-data) per servo of a sync/bulk instruction."""
        if inst in (P.INST_SYNC_READ, P.INST_FAST_SYNC_READ, P.INST_SYNC_WRITE):
            addr, n = p[0] | p[1] << 8, p[2] | p[3] << 8
            if inst == P.INST_SYNC_WRITE:
                for k in range(4, len(p) - n, n + 1):
                    yield p[k], addr, bytes(p[k + 1 : k + 1 + n])
            else:
                for dxl_id in p[4:]:
                    yield dxl_id, addr, n
            return
        k = 0
        while k + 5 <= len(p):
            dxl_id, addr, n = p[k], p[k + 1] | p[k + 2] << 8, p[k + 3] | p[k + 4] << 8
            if inst == P.INST_BULK_WRITE:
                yield dxl_id, addr, bytes(p[k + 5 : k + 5 + n])
                k += 5 + n
            else:
                yield dxl_id, addr, n
                k += 5

    def _fast_reply(self, reqs, servos, now) -> bytes:
        """One status packet (ID 0xFE) for all: [err id data crc]… with running CRCs, no stuffing.
        A silent servo truncates the chain (the host sees a short packet)."""
        length = 1 + sum(n + 4 for _, _, n in reqs)
        out = bytearray(P.HEADER + bytes([X.BROADCAST_ID, length & 0xFF, length >> 8, P.INST_STATUS]))
        for dxl_id, addr, n in reqs:
            s = servos.get(dxl_id)
            if s is None:
                self.counts["fast_truncated"] += 1
                break
            err, d = s.read(addr, n, now)
            out += bytes([err | s.alert, dxl_id]) + (d or bytes(n))
            out += P.u16(P.crc16(out))
        return bytes(out)

    # --- I/O -----------------------------------------------------------------------------------------
    def _faulted(self, s: EmulatedServo | None, raw: bytes) -> tuple[bytes | None, float]:
        """Apply the fault model to one status packet: (bytes or None if dropped, delay before it)."""
        f, rng = self.faults, self._rng
        drop, corrupt, garbage = rng.random(), rng.random(), rng.random()
        if drop < f.drop_rate:
            self.counts["replies_dropped"] += 1
            return None, 0.0
        if f.late_rate and rng.random() < f.late_rate:  # sent later, from a timer: the bus goes on
            self.counts["replies_late"] += 1
            timer = threading.Timer(f.late_s, self._write_late, (raw,))
            timer.daemon = True
            timer.start()
            return None, 0.0
        if corrupt < f.crc_error_rate:
            raw = raw[:-1] + bytes([raw[-1] ^ 0xA5])
            self.counts["replies_corrupted"] += 1
        if garbage < f.garbage_rate:
            raw = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8))) + raw
            self.counts["garbage_sent"] += 1
        delay = f.latency_s + (rng.uniform(0.0, f.jitter_s) if f.jitter_s else 0.0)
        if s is not None:
            delay += s.table[9] * 2e-6  # Return Delay Time, 2 µs units
        self.counts["replies_sent"] += 1
        return raw, delay

    def _emit_all(self, replies: list[tuple[EmulatedServo | None, bytes]]) -> None:
        """Send status packets in order; back-to-back ones go out in one write."""
        out = bytearray()
        for s, raw in replies:
            data, delay = self._faulted(s, raw)
            if data is None:
                continue
            if delay > 0:
                if out:
                    self._write_all(bytes(out))
                    out.clear()
                time.sleep(delay)
            out += data
        if out:
            self._write_all(bytes(out))

    def _write_late(self, raw: bytes) -> None:
        if not self._stop.is_set():
            self._write_all(raw)

    def _write_all(self, raw: bytes) -> None:
        with self._wlock:  # late replies are written from timer threads: packets never interleave
            self._write_all_locked(raw)

    def _write_all_locked(self, raw: bytes) -> None:
        view, deadline = memoryview(raw), time.monotonic() + 0.05
        while view:
            try:
                n = os.write(self._master, view)
                view = view[n:]
            except BlockingIOError:
                if time.monotonic() > deadline:  # nobody reads the port: the bytes are lost, like on a bus
                    self.counts["tx_overflow"] += 1
                    return
                select.select([], [self._master], [], 0.005)
            except OSError:
                return

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [], 0.2)
            except (OSError, ValueError):
                return
            if self._wake_r in ready or self._stop.is_set():
                return
            try:
                data = os.read(self._master, 65536)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                time.sleep(0.01)
                continue
            try:
                self._emit_all(self.process(data))
            except Exception:  # a bug here must not kill the bus silently
                log.exception("dynamixel emulator: error while handling %r", data[:64])
