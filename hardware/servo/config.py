"""Servo-hand configuration: one YAML file per robot hand, validated on load.

Every error names the file and the key (``configs/leap_hand.yaml: joints[3].lower: …``) and says
how to fix it. See ``configs/leap_hand.yaml`` for the annotated format.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.config import finite_number, read_yaml, short_repr
from gshoi.errors import FileFormatError, GshoiError

from .xseries import BAUD_TO_CODE, MAX_ID, OPERATING_MODES, TICKS_PER_RAD


class ConfigError(FileFormatError):
    """A servo-hand YAML file is malformed; the message names the file and key."""


@dataclass(frozen=True)
class JointConfig:
    """One servo: its bus ID and how its angle maps to ticks.

    servo angle (rad) = π + zero_offset + direction · joint angle; 2048 ticks = π rad.
    """

    name: str
    id: int
    lower: float  # joint limit, rad
    upper: float
    zero_offset: float = 0.0  # rad added to the servo angle at joint angle 0
    direction: int = 1  # +1 or −1
    p_gain: int | None = None  # per-joint overrides of the hand's gains
    i_gain: int | None = None
    d_gain: int | None = None
    source: str | None = None  # LEAP joint that drives this one in `servo play` (default: same name)
    source_scale: float = 1.0


_JOINT_KEYS = {f for f in JointConfig.__dataclass_fields__}
_TOP_KEYS = {
    "name",
    "driver",
    "port",
    "baudrate",
    "protocol",
    "model",
    "operating_mode",
    "gains",
    "goal_current_ma",
    "current_limit_ma",
    "return_delay_time",
    "max_step_rad",
    "reject_abs_rad",
    "retries",
    "dead_retry_s",
    "require_all_servos",
    "fast_sync_read",
    "sim",
    "joints",
}


@dataclass(frozen=True)
class ServoConfig:
    """A servo hand: bus settings, control gains, safety limits and the joints in command order."""

    name: str
    joints: tuple[JointConfig, ...]
    port: str = ""
    baudrate: int = 4_000_000
    protocol: float = 2.0
    model: str | None = None  # expected model name, e.g. XC330-M288 (checked at connect when set)
    operating_mode: int = 5  # current-based position
    p_gain: int = 600
    i_gain: int = 0
    d_gain: int = 200
    goal_current_ma: float | None = 350.0
    current_limit_ma: float | None = None
    return_delay_time: int | None = 0  # Return Delay Time(9) in 2 µs units; None leaves it alone
    max_step_rad: float = 0.1  # per-send cap on |Δ command| per joint
    reject_abs_rad: float = 2.0 * math.pi  # |target| above this is treated like NaN (held)
    retries: int = 2
    dead_retry_s: float = 1.0
    require_all_servos: bool = False
    fast_sync_read: bool = False
    sim_time_constant_s: float = 0.05
    source: str = "<ServoConfig>"  # where it came from, for error messages
    extras: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        src = self.source

        def bad(key: str, msg: str) -> ConfigError:
            return ConfigError(f"{src}: {key}: {msg}")

        if not self.joints:
            raise bad("joints", "at least one joint is needed")
        if self.protocol != 2.0:
            raise bad("protocol", f"only Protocol 2.0 is supported, got {self.protocol}")
        if self.baudrate not in BAUD_TO_CODE:
            raise bad(
                "baudrate", f"{self.baudrate} is not a DYNAMIXEL baud rate; use one of {sorted(BAUD_TO_CODE)}"
            )
        if self.operating_mode not in OPERATING_MODES or self.operating_mode not in (3, 4, 5):
            raise bad(
                "operating_mode", f"{self.operating_mode}: a hand needs 3 (position), 4 or 5 (current-based)"
            )
        for key in ("p_gain", "i_gain", "d_gain"):
            v = getattr(self, key)
            if not (isinstance(v, int) and 0 <= v <= 16383):
                raise bad(f"gains.{key[0]}", f"must be an integer 0…16383, got {v!r}")
        if self.goal_current_ma is not None and not (0 < self.goal_current_ma < 10_000):
            raise bad("goal_current_ma", f"must be positive (mA), got {self.goal_current_ma}")
        if self.current_limit_ma is not None and not (0 < self.current_limit_ma < 10_000):
            raise bad("current_limit_ma", f"must be positive (mA), got {self.current_limit_ma}")
        if (
            self.current_limit_ma is not None
            and self.goal_current_ma is not None
            and self.goal_current_ma > self.current_limit_ma
        ):
            raise bad("goal_current_ma", "exceeds current_limit_ma; lower it or raise the limit")
        if self.return_delay_time is not None and not (0 <= self.return_delay_time <= 254):
            raise bad(
                "return_delay_time", f"must be 0…254 (2 µs units) or null, got {self.return_delay_time}"
            )
        if not (math.isfinite(self.max_step_rad) and 0 < self.max_step_rad <= math.pi):
            raise bad("max_step_rad", f"must be in (0, π], got {self.max_step_rad}")
        if not (self.max_step_rad * TICKS_PER_RAD >= 1):
            raise bad("max_step_rad", "is below one servo tick (0.0015 rad); nothing could ever move")
        if not (math.isfinite(self.reject_abs_rad) and self.reject_abs_rad > 0):
            raise bad("reject_abs_rad", f"must be positive, got {self.reject_abs_rad}")
        if not (isinstance(self.retries, int) and 0 <= self.retries <= 10):
            raise bad("retries", f"must be an integer 0…10, got {self.retries!r}")
        if not (self.dead_retry_s > 0):
            raise bad("dead_retry_s", f"must be positive, got {self.dead_retry_s}")
        if not (self.sim_time_constant_s > 0):
            raise bad("sim.time_constant_s", f"must be positive, got {self.sim_time_constant_s}")
        seen_ids: dict[int, str] = {}
        seen_names: set[str] = set()
        for i, j in enumerate(self.joints):
            key = f"joints[{i}]"
            if not j.name or not isinstance(j.name, str):
                raise bad(f"{key}.name", "every joint needs a name")
            if j.name in seen_names:
                raise bad(f"{key}.name", f"{j.name!r} appears twice")
            seen_names.add(j.name)
            if not (isinstance(j.id, int) and 0 <= j.id <= MAX_ID):
                raise bad(f"{key}.id", f"must be an integer 0…{MAX_ID}, got {j.id!r}")
            if j.id in seen_ids:
                raise bad(f"{key}.id", f"ID {j.id} is already used by {seen_ids[j.id]!r}")
            seen_ids[j.id] = j.name
            for k in ("lower", "upper", "zero_offset", "source_scale"):
                v = getattr(j, k)
                if not (isinstance(v, int | float) and math.isfinite(v)):
                    raise bad(f"{key}.{k}", f"must be a finite number, got {v!r}")
            if not j.lower < j.upper:
                raise bad(f"{key}.lower", f"must be below upper ({j.lower} ≥ {j.upper})")
            if j.upper - j.lower > 2 * math.pi:
                raise bad(
                    f"{key}",
                    f"lower…upper = {j.lower:g}…{j.upper:g} is wider than one turn (2π rad); check the "
                    "limits' units (radians)",
                )
            if j.direction not in (1, -1):
                raise bad(f"{key}.direction", f"must be 1 or -1, got {j.direction!r}")
            for g in ("p_gain", "i_gain", "d_gain"):
                v = getattr(j, g)
                if v is not None and not (isinstance(v, int) and 0 <= v <= 16383):
                    raise bad(f"{key}.{g}", f"must be an integer 0…16383, got {v!r}")
            lo, hi = sorted(self._servo_rad(j, x) for x in (j.lower, j.upper))
            if self.operating_mode == 3 and (lo < 0 or hi > 2 * math.pi):
                raise bad(
                    f"{key}", "limits leave the servo's 0…4095 range, which position mode 3 cannot reach"
                )

    @staticmethod
    def _servo_rad(j: JointConfig, q: float) -> float:
        return math.pi + j.zero_offset + j.direction * q

    # --- arrays in joint order -------------------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self.joints)

    @property
    def ids(self) -> list[int]:
        return [j.id for j in self.joints]

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints], dtype=np.float64)

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints], dtype=np.float64)

    @property
    def zero_offsets(self) -> np.ndarray:
        return np.array([j.zero_offset for j in self.joints], dtype=np.float64)

    @property
    def directions(self) -> np.ndarray:
        return np.array([j.direction for j in self.joints], dtype=np.float64)

    def gains(self, j: JointConfig) -> tuple[int, int, int]:
        """(P, I, D) for one joint, per-joint overrides first."""
        return (
            self.p_gain if j.p_gain is None else j.p_gain,
            self.i_gain if j.i_gain is None else j.i_gain,
            self.d_gain if j.d_gain is None else j.d_gain,
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> ServoConfig:
        return load_servo_config(path)


def _num(src: str, key: str, value: Any, kind: type = float) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{src}: {key}: expected a number, got {short_repr(value)}")
    if not finite_number(value):  # NaN, ±inf, or an int beyond float range
        raise ConfigError(f"{src}: {key}: expected a finite number, got {short_repr(value)}")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise ConfigError(f"{src}: {key}: expected an integer, got {value!r}")
        return int(value)
    return float(value)


def _name(src: str, key: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise ConfigError(f"{src}: {key}: expected a name, got {short_repr(value)}")
    return str(value)


def _opt(src: str, key: str, value: Any, kind: type = float) -> Any:
    return None if value is None else _num(src, key, value, kind)


def config_from_dict(data: Any, source: str = "<dict>") -> ServoConfig:
    """Build and validate a :class:`ServoConfig` from parsed YAML."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: the top level must be a mapping of keys (name, port, joints, …)")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) {sorted(map(short_repr, unknown))}; known keys: {sorted(_TOP_KEYS)}"
        )
    if "joints" not in data:
        raise ConfigError(f"{source}: joints: missing; list one mapping per servo (name, id, lower, upper)")
    driver = data.get("driver", "dynamixel")
    if driver != "dynamixel":
        raise ConfigError(f"{source}: driver: only 'dynamixel' is supported, got {short_repr(driver)}")
    joints_raw = data["joints"]
    if not isinstance(joints_raw, list) or not joints_raw:
        raise ConfigError(f"{source}: joints: must be a non-empty list of mappings")
    joints = []
    for i, jr in enumerate(joints_raw):
        key = f"joints[{i}]"
        if not isinstance(jr, dict):
            raise ConfigError(f"{source}: {key}: must be a mapping (name, id, lower, upper, …)")
        unknown = set(jr) - _JOINT_KEYS
        if unknown:
            raise ConfigError(
                f"{source}: {key}: unknown key(s) {sorted(map(short_repr, unknown))}; "
                f"known: {sorted(_JOINT_KEYS)}"
            )
        for req in ("name", "id", "lower", "upper"):
            if req not in jr:
                raise ConfigError(f"{source}: {key}.{req}: missing")
        joints.append(
            JointConfig(
                name=_name(source, f"{key}.name", jr["name"]),
                id=_num(source, f"{key}.id", jr["id"], int),
                lower=_num(source, f"{key}.lower", jr["lower"]),
                upper=_num(source, f"{key}.upper", jr["upper"]),
                zero_offset=_num(source, f"{key}.zero_offset", jr.get("zero_offset", 0.0)),
                direction=_num(source, f"{key}.direction", jr.get("direction", 1), int),
                p_gain=_opt(source, f"{key}.p_gain", jr.get("p_gain"), int),
                i_gain=_opt(source, f"{key}.i_gain", jr.get("i_gain"), int),
                d_gain=_opt(source, f"{key}.d_gain", jr.get("d_gain"), int),
                source=None if jr.get("source") is None else _name(source, f"{key}.source", jr["source"]),
                source_scale=_num(source, f"{key}.source_scale", jr.get("source_scale", 1.0)),
            )
        )
    gains = data.get("gains", {}) or {}
    if not isinstance(gains, dict) or set(gains) - {"p", "i", "d"}:
        extra = sorted(map(short_repr, set(gains) - {"p", "i", "d"})) if isinstance(gains, dict) else []
        raise ConfigError(
            f"{source}: gains: must be a mapping with keys p, i, d" + (f" (unknown: {extra})" * bool(extra))
        )
    sim = data.get("sim", {}) or {}
    if not isinstance(sim, dict) or set(sim) - {"time_constant_s"}:
        extra = sorted(map(short_repr, set(sim) - {"time_constant_s"})) if isinstance(sim, dict) else []
        raise ConfigError(
            f"{source}: sim: must be a mapping with key time_constant_s"
            + (f" (unknown: {extra})" * bool(extra))
        )
    kw: dict[str, Any] = {}
    for key, kind in (
        ("baudrate", int),
        ("protocol", float),
        ("operating_mode", int),
        ("max_step_rad", float),
        ("reject_abs_rad", float),
        ("retries", int),
        ("dead_retry_s", float),
    ):
        if key in data:
            kw[key] = _num(source, key, data[key], kind)
    for key, kind in (("goal_current_ma", float), ("current_limit_ma", float), ("return_delay_time", int)):
        if key in data:
            kw[key] = _opt(source, key, data[key], kind)
    for key in ("require_all_servos", "fast_sync_read"):
        if key in data:
            if not isinstance(data[key], bool):
                raise ConfigError(f"{source}: {key}: expected true or false, got {short_repr(data[key])}")
            kw[key] = data[key]
    for g in ("p", "i", "d"):
        if g in gains:
            kw[f"{g}_gain"] = _num(source, f"gains.{g}", gains[g], int)
    if "time_constant_s" in sim:
        kw["sim_time_constant_s"] = _num(source, "sim.time_constant_s", sim["time_constant_s"])
    return ServoConfig(
        name=_name(source, "name", data.get("name", Path(source).stem)),
        joints=tuple(joints),
        port=_name(source, "port", data.get("port", "") or ""),
        model=None if data.get("model") is None else _name(source, "model", data["model"]),
        source=source,
        **kw,
    )


def load_servo_config(path: str | Path) -> ServoConfig:
    """Read and validate a servo-hand YAML file; anything wrong in it is a :class:`ConfigError`."""
    path = Path(path)
    hint = "see configs/leap_hand.yaml for the format"
    try:
        data = read_yaml(path, "servo config", mapping=False, hint=hint)
    except FileFormatError as exc:  # unreadable YAML: still a servo config error
        raise ConfigError(str(exc)) from exc
    try:
        return config_from_dict(data, str(path))
    except GshoiError:
        raise
    except (TypeError, ValueError) as exc:  # pragma: no cover - defensive: unexpected value types
        raise ConfigError(f"{path}: {exc}") from exc
