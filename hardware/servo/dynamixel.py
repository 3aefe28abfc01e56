"""DYNAMIXEL X-series hand (e.g. the LEAP hand) through the unmodified ``dynamixel-sdk``, Protocol 2.0.

At connect, with torque off: ping every ID, set the operating mode (5, current-based position),
Return Delay Time, P/I/D gains and goal current, set the goal to the present position, then enable
torque. Each ``send`` is one GroupSyncWrite of goal positions (116, 4 bytes); each ``read`` is one
GroupSyncRead (or fast sync read) of 10 bytes from 126: present current, velocity and position.

Comm errors are counted and retried. A servo that stops answering is logged once, marked dead,
dropped from the sync packets (so the others keep working) and pinged again every
``dead_retry_s``; when it answers it is reconfigured and rejoins, holding its present position.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Protocol

import numpy as np

import hardware.servo.xseries as X
from gshoi.errors import require
from hardware.errors import DeviceError, NoResponseError

from .base import ServoHand, ServoState
from .config import ServoConfig

log = logging.getLogger(__name__)

COMM_SUCCESS = 0
COMM_PORT_BUSY = -1000
COMM_TX_FAIL = -1001
COMM_RX_TIMEOUT = -3001
COMM_RX_CORRUPT = -3002


class DynamixelBus(Protocol):
    """The few bus operations the driver needs (implemented by :class:`SdkBus` over dynamixel-sdk)."""

    is_open: bool

    def open(self) -> None: ...
    def close(self) -> None: ...
    def release(self) -> None: ...
    def ping(self, dxl_id: int) -> tuple[int, int, int]: ...
    def write(self, dxl_id: int, address: int, size: int, value: int) -> tuple[int, int]: ...
    def read(self, dxl_id: int, address: int, size: int) -> tuple[bytes | None, int, int]: ...
    def broadcast_write(self, address: int, size: int, value: int) -> int: ...
    def sync_write(self, address: int, size: int, values: dict[int, int]) -> int: ...
    def sync_read(
        self, address: int, size: int, ids: list[int], fast: bool
    ) -> tuple[dict[int, bytes], int]: ...


class SdkBus:
    """:class:`DynamixelBus` over dynamixel-sdk's PortHandler/PacketHandler/GroupSync*.

    A status packet that comes after the SDK gave up waiting (a reply later than its ~34 ms
    timeout) would be taken as the answer to the *next* request to that servo: Protocol 2.0
    replies carry the ID but not the request. So after a timeout the next transaction first
    waits ``settle_s`` (late replies land and the SDK's clearPort drops them), and a reply
    whose length is not the one asked for counts as corrupt (``COMM_RX_CORRUPT``), never as data.
    """

    def __init__(self, port: str, baudrate: int, *, settle_s: float = 0.01) -> None:
        self.sdk = require("dynamixel_sdk", "hardware")
        self.port_name, self.baudrate = port, baudrate
        self.port = self.sdk.PortHandler(port)
        self.ph = self.sdk.PacketHandler(2.0)
        self._sync_reads: dict[tuple, object] = {}
        self._sync_writes: dict[tuple, object] = {}
        self.settle_s = float(settle_s)
        self._late_until = 0.0
        self.settles = 0  # transactions that waited for late replies

    def _settle(self) -> None:
        wait = self._late_until - time.monotonic()
        if wait > 0:
            self.settles += 1
            time.sleep(wait)
        self._late_until = 0.0

    def _after(self, comm: int) -> int:
        if comm == COMM_RX_TIMEOUT:
            self._late_until = time.monotonic() + self.settle_s
        return comm

    def open(self) -> None:
        try:
            ok = self.port.openPort() and self.port.setBaudRate(self.baudrate)
        except Exception as exc:  # serial.SerialException, OSError
            raise DeviceError(
                f"cannot open {self.port_name}: {exc}. Check the path (`ls /dev/ttyUSB* /dev/ttyACM*`), the "
                "cable and permissions (add yourself to the 'dialout' group)"
            ) from exc
        if not ok:
            raise DeviceError(
                f"cannot open {self.port_name} at {self.baudrate} baud (unsupported baud rate?)"
            )

    @property
    def is_open(self) -> bool:
        return bool(self.port.is_open)

    def close(self) -> None:
        if self.port.is_open:
            self.port.closePort()

    def release(self) -> None:
        """Forget a transaction cut short (e.g. by a signal) so the port can be used again."""
        self.port.is_using = False

    def ping(self, dxl_id: int) -> tuple[int, int, int]:
        self._settle()
        model, comm, err = self.ph.ping(self.port, dxl_id)
        return model, self._after(comm), err

    def write(self, dxl_id: int, address: int, size: int, value: int) -> tuple[int, int]:
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[size]
        self._settle()
        comm, err = fn(self.port, dxl_id, address, X.to_unsigned(value, size))
        return self._after(comm), err

    def read(self, dxl_id: int, address: int, size: int) -> tuple[bytes | None, int, int]:
        self._settle()
        data, comm, err = self.ph.readTxRx(self.port, dxl_id, address, size)
        if comm == COMM_SUCCESS and len(data) != size:  # a stale reply to another request
            comm = COMM_RX_CORRUPT
        return (bytes(data) if comm == COMM_SUCCESS else None), self._after(comm), err

    def broadcast_write(self, address: int, size: int, value: int) -> int:
        return self.ph.writeTxOnly(
            self.port,
            X.BROADCAST_ID,
            address,
            size,
            list(X.to_unsigned(value, size).to_bytes(size, "little")),
        )

    def sync_write(self, address: int, size: int, values: dict[int, int]) -> int:
        group = self._sync_writes.get((address, size))
        if group is None:
            group = self._sync_writes[(address, size)] = self.sdk.GroupSyncWrite(
                self.port, self.ph, address, size
            )
        group.clearParam()
        for dxl_id, v in values.items():
            group.addParam(dxl_id, list(X.to_unsigned(v, size).to_bytes(size, "little")))
        self._settle()
        return group.txPacket()

    def sync_read(self, address: int, size: int, ids: list[int], fast: bool) -> tuple[dict[int, bytes], int]:
        key = (address, size, tuple(ids))
        group = self._sync_reads.get(key)
        if group is None:
            self._sync_reads = {k: g for k, g in self._sync_reads.items() if k[:2] != (address, size)}
            group = self._sync_reads[key] = self.sdk.GroupSyncRead(self.port, self.ph, address, size)
            for dxl_id in ids:
                group.addParam(dxl_id)
        self._settle()
        comm = self._after(group.fastSyncRead() if fast else group.txRxPacket())
        if comm != COMM_SUCCESS:
            return {}, comm
        out = {}
        for dxl_id in ids:
            data = group.data_dict.get(dxl_id)
            if not group.isAvailable(dxl_id, address, size) or data is None or len(data) < size:
                return {}, COMM_RX_CORRUPT  # short: a stale reply to another request of that servo
            out[dxl_id] = bytes(data[:size])
        return out, COMM_SUCCESS


class DynamixelServoHand(ServoHand):
    """A hand of DYNAMIXEL X-series servos (see module docstring)."""

    def __init__(
        self,
        config: ServoConfig,
        port: str | None = None,
        *,
        baudrate: int | None = None,
        bus: DynamixelBus | None = None,
        clock=time.monotonic,
    ) -> None:
        super().__init__(config)
        self.port = port or config.port
        self.baudrate = baudrate or config.baudrate
        self._bus = bus
        self._own_bus = bus is None
        self._clock = clock
        n = config.num_joints
        self._ids = np.array(config.ids)
        self._offsets = config.zero_offsets
        self._dirs = config.directions
        t_a, t_b = self._ticks_f(config.lower), self._ticks_f(config.upper)
        self._lo_t = np.ceil(np.minimum(t_a, t_b) - 1e-9).astype(np.int64)
        self._hi_t = np.floor(np.maximum(t_a, t_b) + 1e-9).astype(np.int64)
        self._cap_t = math.floor(config.max_step_rad * X.TICKS_PER_RAD + 1e-9)
        self._last_t = np.full(n, X.CENTER_TICKS, dtype=np.int64)
        self._alive = np.zeros(n, dtype=bool)
        self._unit_ma = np.ones(n)
        self._models: dict[int, int] = {}
        self._state = ServoState(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool))
        self._next_retry = 0.0
        self._retry_cursor = 0
        self._errs = dict.fromkeys(
            (
                "comm_errors",
                "retries",
                "rx_timeouts",
                "rx_corrupt",
                "tx_errors",
                "port_busy",
                "servo_errors",
                "read_fallbacks",
                "write_failures",
                "died",
                "revived",
            ),
            0,
        )
        self._errors_by_id: dict[int, int] = {}
        self._alerted: set[int] = set()

    # --- conversions -------------------------------------------------------------------------
    def _ticks_f(self, q: np.ndarray) -> np.ndarray:
        return (math.pi + self._offsets + self._dirs * np.asarray(q, dtype=np.float64)) * X.TICKS_PER_RAD

    def _rad(self, ticks: np.ndarray) -> np.ndarray:
        return (np.asarray(ticks, dtype=np.float64) / X.TICKS_PER_RAD - math.pi - self._offsets) * self._dirs

    @property
    def dead_ids(self) -> list[int]:
        return [int(i) for i in self._ids[~self._alive]]

    # --- bookkeeping -------------------------------------------------------------------------
    def _comm(self, comm: int, err: int = 0, dxl_id: int | None = None) -> bool:
        """Count a transaction's outcome; True if it succeeded."""
        if err and dxl_id is not None:
            self._errs["servo_errors"] += 1
            if err & 0x80 and dxl_id not in self._alerted:
                self._alerted.add(dxl_id)
                log.warning(
                    "servo %d reports a hardware error (alert bit); check Hardware Error Status(70)", dxl_id
                )
        if comm == COMM_SUCCESS:
            return True
        self._errs["comm_errors"] += 1
        kind = {COMM_RX_TIMEOUT: "rx_timeouts", COMM_RX_CORRUPT: "rx_corrupt", COMM_PORT_BUSY: "port_busy"}
        self._errs[kind.get(comm, "tx_errors")] += 1
        if dxl_id is not None:
            self._errors_by_id[dxl_id] = self._errors_by_id.get(dxl_id, 0) + 1
        return False

    def _retry(self, fn, dxl_id: int | None = None):
        """Call ``fn() -> (value, comm, err)`` up to 1 + retries times."""
        for attempt in range(self.config.retries + 1):
            if attempt:
                self._errs["retries"] += 1
            value, comm, err = fn()
            if self._comm(comm, err, dxl_id):
                return value, err
        return None, None

    def _write(self, dxl_id: int, name: str, value: int) -> bool:
        f = X.FIELDS[name]
        ok, err = self._retry(lambda: (True, *self._bus.write(dxl_id, f.address, f.size, value)), dxl_id)
        if ok and err & 0x7F:  # bit 7 is the hardware alert, reported by _comm; the rest is a refusal
            raise DeviceError(f"servo {dxl_id} refused {name}={value} (status error {err & 0x7F})")
        return bool(ok)

    def _read_field(self, dxl_id: int, name: str) -> int | None:
        f = X.FIELDS[name]
        data, _ = self._retry(lambda: self._bus.read(dxl_id, f.address, f.size), dxl_id)
        if data is None:
            return None
        v = int.from_bytes(data, "little")
        return X.to_signed(v, f.size) if f.signed else v

    def _mark_dead(self, i: int) -> None:
        if self._alive[i]:
            self._alive[i] = False
            self._errs["died"] += 1
            j = self.config.joints[i]
            log.warning(
                "servo %d (%s) stopped answering: marked dead, the others keep running; retry every %.1f s",
                j.id,
                j.name,
                self.config.dead_retry_s,
            )

    # --- connect / configure -----------------------------------------------------------------
    def _connect(self) -> None:
        if self._bus is None:
            self._bus = SdkBus(self.port, self.baudrate)
        self._alive[:] = False
        self._next_retry = self._clock() + self.config.dead_retry_s
        self._bus.open()
        self.torque_enabled = True  # from here on, failures must disable torque
        missing = []
        for i, j in enumerate(self.config.joints):
            model, _ = self._retry(lambda j=j: self._bus.ping(j.id), j.id)
            if model is None:
                missing.append(j.id)
                continue
            self._models[j.id] = model
            self._alive[i] = True
        if len(missing) == self.config.num_joints:
            raise NoResponseError(
                f"no servo answered on {self.port} at {self.baudrate} baud (IDs {self.config.ids}); "
                "check power, "
                f"cable and baud rate, or list what is on the bus with `gshoi servo scan --port {self.port}`"
            )
        if missing:
            if self.config.require_all_servos:
                raise DeviceError(
                    f"servos {missing} did not answer on {self.port} (require_all_servos is set)"
                )
            log.warning(
                "servos %s did not answer on %s: marked dead, retried every %.1f s",
                missing,
                self.port,
                self.config.dead_retry_s,
            )
        for i in np.flatnonzero(self._alive):
            if not self._configure(int(i)):
                self._mark_dead(int(i))
        self._read_state()
        self._last_t = np.where(
            self._alive, np.rint(self._ticks_f(self._state.position)), self._last_t
        ).astype(np.int64)
        self._command = self._rad(self._last_t)
        alive = [int(i) for i in np.flatnonzero(self._alive)]
        self._sync_goals(alive)
        for i in alive:
            if not self._write(int(self._ids[i]), "torque_enable", 1):
                self._mark_dead(i)
        self._next_retry = self._clock() + self.config.dead_retry_s

    def _configure(self, i: int) -> bool:
        """Torque off, then mode/delay/limits (EEPROM, only if different), gains and goal current."""
        cfg, j = self.config, self.config.joints[i]
        dxl_id = j.id
        number = self._models.get(dxl_id, 0)
        model = X.MODEL_BY_NUMBER.get(number)
        if cfg.model and model and model.name != X.find_model(cfg.model).name:
            log.warning("servo %d is a %s, the config expects %s", dxl_id, model.name, cfg.model)
        if model is None:
            log.warning("servo %d has unknown model number %d: assuming 1 mA current units", dxl_id, number)
        self._unit_ma[i] = model.current_unit_ma if model else 1.0
        if not self._write(dxl_id, "torque_enable", 0):
            return False
        eeprom = [("operating_mode", cfg.operating_mode)]
        if cfg.return_delay_time is not None:
            eeprom.append(("return_delay_time", cfg.return_delay_time))
        if cfg.current_limit_ma is not None:
            eeprom.append(("current_limit", round(cfg.current_limit_ma / self._unit_ma[i])))
        for name, value in eeprom:
            present = self._read_field(dxl_id, name)
            if present is None:
                return False
            if present != value and not self._write(dxl_id, name, value):
                return False
        mode = self._read_field(dxl_id, "operating_mode")
        if mode is not None and mode != cfg.operating_mode:  # read again before calling it a refusal
            mode = self._read_field(dxl_id, "operating_mode")
        if mode is None:  # the read-back got no answer: a comm failure, not a refusal (retried later)
            return False
        if mode != cfg.operating_mode:
            raise DeviceError(
                f"servo {dxl_id} did not accept operating mode {cfg.operating_mode} (it reads {mode})"
            )
        p, ig, d = cfg.gains(j)
        for name, value in (("position_p_gain", p), ("position_i_gain", ig), ("position_d_gain", d)):
            if not self._write(dxl_id, name, value):
                return False
        if cfg.goal_current_ma is not None and cfg.operating_mode == 5:
            limit = self._read_field(dxl_id, "current_limit")
            if limit is None:
                return False
            raw = round(cfg.goal_current_ma / self._unit_ma[i])
            if raw > limit:
                log.warning(
                    "servo %d: goal current %.0f mA exceeds its Current Limit(38) %.0f mA; using the limit",
                    dxl_id,
                    cfg.goal_current_ma,
                    limit * self._unit_ma[i],
                )
                raw = limit
            if not self._write(dxl_id, "goal_current", raw):
                return False
        return True

    # --- dead servos ----------------------------------------------------------------------------
    def _maybe_revive(self) -> None:
        if self._alive.all() or self._clock() < self._next_retry:
            return
        self._next_retry = self._clock() + self.config.dead_retry_s
        dead = np.flatnonzero(~self._alive)
        i = int(dead[self._retry_cursor % len(dead)])
        self._retry_cursor += 1
        dxl_id = int(self._ids[i])
        model, comm, _ = self._bus.ping(dxl_id)
        if comm != COMM_SUCCESS:
            return
        self._models[dxl_id] = model
        self._alive[i] = True
        try:
            ok = self._configure(i)
            data, _ = self._retry(lambda: self._bus.read(dxl_id, X.STATE_ADDRESS, X.STATE_LENGTH), dxl_id)
            ok = ok and data is not None
            if ok:
                self._store(i, data)
                self._last_t[i] = int(np.rint(self._ticks_f(self._state.position)[i]))
                self._command[i] = self._rad(self._last_t)[i]
                ok = self._write(dxl_id, "goal_position", int(self._last_t[i]))
                ok = ok and self._write(dxl_id, "torque_enable", 1)
        except DeviceError as exc:
            log.warning("servo %d answered again but could not be configured: %s", dxl_id, exc)
            ok = False
        if ok:
            self._errs["revived"] += 1
            log.warning(
                "servo %d (%s) answers again: reconfigured, torque on", dxl_id, self.config.joints[i].name
            )
        else:
            self._alive[i] = False

    # --- commands --------------------------------------------------------------------------------
    def _sync_goals(self, idx: list[int]) -> bool:
        values = {int(self._ids[i]): int(self._last_t[i]) for i in idx}
        if not values:
            return True
        ok, _ = self._retry(lambda: (True, self._bus.sync_write(X.ADDR["goal_position"], 4, values), 0))
        if not ok:
            self._errs["write_failures"] += 1
        return bool(ok)

    def _write_command(self, command: np.ndarray) -> np.ndarray:
        self._maybe_revive()
        t = np.rint(self._ticks_f(command)).astype(np.int64)
        t = np.clip(t, self._last_t - self._cap_t, self._last_t + self._cap_t)
        inside = (self._last_t >= self._lo_t) & (self._last_t <= self._hi_t)
        t = np.where(inside, np.clip(t, self._lo_t, self._hi_t), t)
        alive = np.flatnonzero(self._alive)
        previous = self._last_t.copy()
        self._last_t[alive] = t[alive]
        if not self._sync_goals([int(i) for i in alive]):
            self._last_t = previous
        return self._rad(self._last_t)

    # --- state -------------------------------------------------------------------------------------
    def _store(self, i: int, data: bytes) -> None:
        cur = X.to_signed(int.from_bytes(data[0:2], "little"), 2)
        vel = X.to_signed(int.from_bytes(data[2:6], "little"), 4)
        pos = X.to_signed(int.from_bytes(data[6:10], "little"), 4)
        d = self._dirs[i]
        self._state.position[i] = (pos / X.TICKS_PER_RAD - math.pi - self._offsets[i]) * d
        self._state.velocity[i] = vel * X.VELOCITY_UNIT_RAD_S * d
        self._state.current[i] = cur * self._unit_ma[i] * d

    def _read_state(self) -> ServoState:
        idx = [int(i) for i in np.flatnonzero(self._alive)]
        ids = [int(self._ids[i]) for i in idx]
        got = np.zeros(self.num_joints, dtype=bool)
        if ids:
            data = None
            for attempt in range(self.config.retries + 1):
                if attempt:
                    self._errs["retries"] += 1
                data, comm = self._bus.sync_read(
                    X.STATE_ADDRESS, X.STATE_LENGTH, ids, self.config.fast_sync_read
                )
                if self._comm(comm):
                    break
                data = None
            if data is None:  # find out who is silent: one read per servo
                self._errs["read_fallbacks"] += 1
                data = {}
                for i, dxl_id in zip(idx, ids, strict=True):
                    d, _ = self._retry(
                        lambda dxl_id=dxl_id: self._bus.read(dxl_id, X.STATE_ADDRESS, X.STATE_LENGTH), dxl_id
                    )
                    if d is None:
                        self._mark_dead(i)
                    else:
                        data[dxl_id] = d
            for i, dxl_id in zip(idx, ids, strict=True):
                if dxl_id in data:
                    self._store(i, data[dxl_id])
                    got[i] = True
        self._maybe_revive()
        s = self._state
        return ServoState(s.position.copy(), s.velocity.copy(), s.current.copy(), got)

    # --- shutdown --------------------------------------------------------------------------------
    def _emergency_stop(self) -> None:
        if self._bus is not None and self._bus.is_open:
            self._bus.release()
            self._bus.broadcast_write(X.ADDR["torque_enable"], 1, 0)

    def _disconnect(self) -> None:
        """Torque off: a broadcast (every servo on the bus, no reply), then a confirmed write per live
        servo. Every step is tried even if an earlier one raised: a failing broadcast must not skip
        the per-servo writes, nor one servo's failure the others. Raises :class:`DeviceError` only
        when torque may still be on (the broadcast failed and a servo could not be confirmed)."""
        bus = self._bus
        if bus is None or not bus.is_open:
            return
        errors: list[BaseException] = []

        def attempt(what: str, fn) -> object:
            try:
                return fn()
            except Exception as exc:
                errors.append(exc)
                log.error("torque off on %s: %s failed: %r", self.port, what, exc)
                return None

        def broadcast() -> bool:
            sent = attempt(
                "the broadcast torque-off",
                lambda: bus.broadcast_write(X.ADDR["torque_enable"], 1, 0),  # every servo, no reply
            )
            return sent is not None

        try:
            attempt("releasing the port", bus.release)
            broadcast_ok = broadcast()
            failed = []
            for i, j in enumerate(self.config.joints):  # all of them when no broadcast went out
                if (self._alive[i] or not broadcast_ok) and not attempt(
                    f"torque off of servo {j.id}", lambda j=j: self._write(j.id, "torque_enable", 0)
                ):
                    failed.append(j.id)
            if failed and not broadcast_ok:
                broadcast_ok = broadcast()  # once more: it is what reaches a servo that does not answer
            if failed and not broadcast_ok:
                raise DeviceError(
                    f"torque may still be on: the broadcast torque-off failed on {self.port} and servos "
                    f"{failed} did not confirm torque off ({errors[0]!r}); switch the hand's power off"
                ) from errors[0]
            if failed:
                log.warning(
                    "could not confirm torque off on servos %s (broadcast torque-off was sent)", failed
                )
        finally:
            try:
                bus.close()
            finally:
                if self._own_bus:
                    self._bus = None

    def _active_mask(self) -> np.ndarray:
        return self._alive.copy()

    def _device_stats(self) -> dict:
        out = dict(self._errs)
        out["dead_ids"] = self.dead_ids
        out["errors_by_id"] = {str(k): v for k, v in sorted(self._errors_by_id.items())}
        if self._bus is not None:
            out["late_reply_settles"] = int(getattr(self._bus, "settles", 0))
        out["port"] = self.port
        out["baudrate"] = self.baudrate
        return out
