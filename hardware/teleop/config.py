"""Settings of the teleop loop (``gshoi teleop --config YAML``), validated when built.

Every field has a safe default; a YAML file (the mapping itself or under a top-level
``teleop:`` key) overrides some of them through :func:`gshoi.config.load_dataclass`, so an
unknown key, a wrong type or a bad value is an error naming the file and the key. Command-line
flags (``--rate``, ``--filter``, ``--denoise``) override the file. Times are seconds, angles
radians in the servo config's joint order.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from gshoi.errors import GshoiError

FILTERS = ("off", "oneeuro")
DENOISE_MODES = ("off", "trigger", "online")
SIDES = ("right", "left")


class TeleopConfigError(GshoiError, ValueError):
    """A teleop setting is out of range (a ValueError too, so that the YAML loader names the file)."""


@dataclass
class TeleopConfig:
    """What the control loop does and when its safety rules fire (docs/teleop.md, "Safety").

    Attributes:
        rate_hz: control-loop rate (ticks per second).
        side: the hand that drives the robot ("right" or "left"); frames of the other side are
            refused by the hand-side gate.
        min_confidence: a frame whose mean keypoint confidence is below this is refused
            (the confidence gate) and the hand holds.
        hold_after_s: watchdog: no valid frame for this long → hold the last command, and from
            then on re-engaging needs ``reengage_s`` of valid tracking.
        rest_after_s: watchdog: no valid frame for this long → ease to ``rest_pose``.
        rest_ease_s: duration of the ease to the rest pose.
        reengage_s: valid tracking needed, without a gap or a refused frame, before the hand
            follows again after the watchdog fired (filters and warm starts are reset first).
        ramp_s: at start and on re-engaging, the command blends from where the hand is to the
            tracked target over this long (smoothstep), never faster than the servo's step cap.
        rest_pose: [J] rest angles in the servo config's joint order; empty: the flat hand
            (0, clipped into the limits).
        filter: "off" or "oneeuro" (the One Euro filter on the IK keypoints).
        oneeuro_min_cutoff, oneeuro_beta_wrist, oneeuro_beta_fingers, oneeuro_d_cutoff: One Euro
            parameters (Hz, s/m); wrist position and wrist-relative finger keypoints apart.
        denoise: "off", "trigger" (denoise the last window on a trigger, ease into it, hold
            until released) or "online" (the online denoiser on every frame, in a worker:
            :mod:`hardware.teleop.online`).
        denoise_frames: frames of the window the trigger denoises (sampled at ``denoise_fps``).
        denoise_fps: frame rate the window is resampled to (the denoiser's training rate).
        trigger_ease_s: duration of the ease into (and back out of) the denoised pose.
        ik_iterations: Levenberg-Marquardt trials per frame of the streaming IK.
        status_interval_s: how often the one-line status on stderr is refreshed.
        record_flush_s: the recorder writes its buffer to the file at least this often.
        stale_after_s: the tracker's frame age above which it reports "stale".
        rt_priority: run the control thread under the real-time scheduler (Linux ``SCHED_FIFO``)
            at this priority, 1–99; 0 (default): the normal scheduler. On a busy machine the
            normal scheduler can start a tick milliseconds late (the thread is runnable but
            another process has the core); a real-time thread preempts them. Needs the right to
            (root, ``CAP_SYS_NICE`` or an ``rtprio`` limit in ``/etc/security/limits.conf``);
            without it the loop logs a warning and runs on the normal scheduler. The thread
            sleeps between ticks, and Linux keeps 5 % of each core for other tasks.
    """

    rate_hz: float = 120.0
    side: str = "right"
    min_confidence: float = 0.3
    hold_after_s: float = 0.1
    rest_after_s: float = 1.0
    rest_ease_s: float = 1.0
    reengage_s: float = 0.3
    ramp_s: float = 1.0
    rest_pose: list[float] = field(default_factory=list)
    filter: str = "off"
    oneeuro_min_cutoff: float = 0.5
    oneeuro_beta_wrist: float = 5.0
    oneeuro_beta_fingers: float = 1.0
    oneeuro_d_cutoff: float = 1.0
    denoise: str = "off"
    denoise_frames: int = 10
    denoise_fps: float = 30.0
    trigger_ease_s: float = 0.3
    ik_iterations: int = 4
    status_interval_s: float = 0.5
    record_flush_s: float = 0.05
    stale_after_s: float = 0.25
    rt_priority: int = 0

    def __post_init__(self) -> None:
        def number(name: str, lo: float, hi: float = math.inf, *, open_lo: bool = False) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise TeleopConfigError(f"teleop config: {name} must be a finite number, got {v!r}")
            if v < lo or v > hi or (open_lo and v == lo):
                rng = f"{'(' if open_lo else '['}{lo:g}, {hi:g}]"
                raise TeleopConfigError(f"teleop config: {name} must be in {rng}, got {v!r}")
            setattr(self, name, float(v))

        number("rate_hz", 1.0, 2000.0)
        number("min_confidence", 0.0, 1.0)
        for name in ("hold_after_s", "rest_after_s", "ramp_s", "rest_ease_s", "trigger_ease_s"):
            number(name, 0.0, 3600.0, open_lo=True)
        for name in ("reengage_s",):
            number(name, 0.0, 3600.0)
        number("status_interval_s", 0.0, 3600.0, open_lo=True)
        number("record_flush_s", 0.0, 0.1, open_lo=True)
        number("stale_after_s", 0.0, 60.0, open_lo=True)
        number("oneeuro_min_cutoff", 0.0, 1e4, open_lo=True)
        number("oneeuro_d_cutoff", 0.0, 1e4, open_lo=True)
        number("oneeuro_beta_wrist", 0.0, 1e6)
        number("oneeuro_beta_fingers", 0.0, 1e6)
        number("denoise_fps", 0.0, 1e4, open_lo=True)
        if self.rest_after_s < self.hold_after_s:
            raise TeleopConfigError(
                f"teleop config: rest_after_s ({self.rest_after_s}) must be ≥ hold_after_s "
                f"({self.hold_after_s})"
            )
        for name, lo, hi in (
            ("denoise_frames", 2, 10_000),
            ("ik_iterations", 1, 10_000),
            ("rt_priority", 0, 99),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise TeleopConfigError(
                    f"teleop config: {name} must be an integer in [{lo}, {hi}], got {v!r}"
                )
        for name, allowed in (("side", SIDES), ("filter", FILTERS), ("denoise", DENOISE_MODES)):
            v = getattr(self, name)
            if v not in allowed:
                raise TeleopConfigError(f"teleop config: {name} must be one of {list(allowed)}, got {v!r}")
        if not isinstance(self.rest_pose, list | tuple):
            raise TeleopConfigError(
                f"teleop config: rest_pose must be a list of angles, got {self.rest_pose!r}"
            )
        pose = []
        for i, v in enumerate(self.rest_pose):
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
                or abs(v) > 2 * math.pi
            ):
                raise TeleopConfigError(
                    f"teleop config: rest_pose[{i}] must be an angle in [-2π, 2π], got {v!r}"
                )
            pose.append(float(v))
        self.rest_pose = pose

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_yaml(cls, path: str | Path) -> TeleopConfig:
        """Settings from a YAML file: the mapping itself or the one under ``teleop:``."""
        from gshoi.config import load_dataclass

        return load_dataclass(cls, path, "teleop config", section="teleop")

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> TeleopConfig:
        """Settings from a mapping (e.g. a recording's header); errors name ``source``."""
        from gshoi.config import dataclass_from_dict

        return dataclass_from_dict(cls, data, source)
