"""Servo fault injection: random targets under bus faults, and what reached the wire."""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from hardware.emulators.faults.common import LEAP_HAND_CONFIG


# =============================================================================================
# Servos: what reached the wire
# =============================================================================================
class WireSafetyMonitor:
    """Checks every Goal Position (116) and Torque Enable (64) write the emulated servos received.

    * ``unsafe_commands``: a goal outside the joint's limits (in ticks, from the config's
      ``lower``/``upper``, ``zero_offset``, ``direction``) that is not a step back towards them;
    * ``step_cap_violations``: with torque on, a goal more than ``max_step_rad`` (in ticks) from
      the servo's previous goal; at torque on, a goal more than that from the shaft.
    """

    def __init__(self, config, emulator) -> None:
        from hardware.servo import xseries as X

        self.tpr = X.TICKS_PER_RAD
        self.cap = config.max_step_rad * self.tpr
        self.limits = {}
        for j in config.joints:
            a = (math.pi + j.zero_offset + j.direction * j.lower) * self.tpr
            b = (math.pi + j.zero_offset + j.direction * j.upper) * self.tpr
            self.limits[j.id] = (min(a, b), max(a, b))
        self.goal = {i: emulator.get(i, "goal_position") for i in self.limits}
        self.counts = Counter()
        self.violations: list[dict] = []
        emulator.observe_writes(self._on_write)

    def _outside(self, dxl_id: int, g: float) -> float:
        lo, hi = self.limits[dxl_id]
        return max(lo - g, g - hi, 0.0)

    def _flag(self, key: str, **info) -> None:
        self.counts[key] += 1
        if len(self.violations) < 20:
            self.violations.append({"kind": key, **info})

    def _on_write(self, w) -> None:
        if w.id not in self.limits:
            return
        raw = w.field(116, 4)
        if raw is not None:
            g = raw - (1 << 32) if raw >= 1 << 31 else raw
            self.counts["goal_writes"] += 1
            ref = self.goal[w.id] if w.torque_before else w.position_before
            out = self._outside(w.id, g)
            if out > 1e-6 and out > self._outside(w.id, ref) + 1.0:
                self._flag("unsafe_commands", id=w.id, goal=g, limits=self.limits[w.id], ref=ref)
            if w.torque_before and abs(g - self.goal[w.id]) > self.cap + 1e-6:
                self._flag("step_cap_violations", id=w.id, goal=g, previous=self.goal[w.id], cap=self.cap)
            if w.error == 0:
                self.goal[w.id] = g
            else:
                self.counts["goal_refused"] += 1
        torque = w.field(64, 1)
        if torque is not None and w.error == 0:
            self.counts["torque_writes"] += 1
            if (
                torque == 1
                and not w.torque_before
                and abs(self.goal[w.id] - w.position_before) > self.cap + 1.0
            ):
                self._flag(
                    "step_cap_violations",
                    id=w.id,
                    goal=self.goal[w.id],
                    shaft=w.position_before,
                    at="torque_on",
                )

    def report(self) -> dict:
        return {
            "goal_writes": self.counts["goal_writes"],
            "goal_refused": self.counts["goal_refused"],
            "torque_writes": self.counts["torque_writes"],
            "unsafe_commands": self.counts["unsafe_commands"],
            "step_cap_violations": self.counts["step_cap_violations"],
            "violations": self.violations,
        }


def fuzz_config(dead_retry_s: float = 0.1, config_path: str | Path = LEAP_HAND_CONFIG):
    """The LEAP hand config with a short dead-servo retry (the fuzz kills servos often)."""
    from hardware.servo import load_servo_config

    return replace(load_servo_config(config_path), dead_retry_s=dead_retry_s)


def random_target(
    rng: np.random.Generator, lower: np.ndarray, upper: np.ndarray, last: np.ndarray
) -> np.ndarray:
    r = rng.random()
    if r < 0.6:  # anywhere, out of the limits by up to 0.5 rad: big jumps
        return rng.uniform(lower - 0.5, upper + 0.5)
    if r < 0.85:  # a small walk from the command in effect
        return last + rng.normal(0.0, 0.05, size=len(last))
    q = rng.uniform(lower, upper)  # some joints NaN, ±Inf or huge
    bad = rng.random(len(q)) < 0.3
    q[bad] = rng.choice([math.nan, math.inf, -math.inf, 1e9, -7.0, 1e308], size=int(bad.sum()))
    return q


def fuzz_servo(
    n_targets: int = 500,
    seed: int = 0,
    *,
    faults: str = "drop=0.01,crc=0.01,garbage=0.01,late=0.003,latency_ms=0.05,jitter_ms=0.2",
    kill_rate: float = 0.004,
    dead_cycles: tuple[int, int] = (5, 60),
    config=None,
) -> dict:
    """Random targets and faults against the bus emulator through :class:`DynamixelServoHand`.

    Each cycle: one random target (:func:`random_target`), ``send``, ``read``; with probability
    ``kill_rate`` a random servo stops answering for a random number of cycles and comes back.
    Returns the emulator's fault counts, the driver's retries/flags, whether every kill was
    flagged (``dead_ids``) and every return noticed (``revived``), and the wire check."""
    from hardware.emulators.dynamixel_bus import DynamixelBusEmulator, FaultConfig
    from hardware.servo.dynamixel import DynamixelServoHand

    config = config or fuzz_config()
    rng = np.random.default_rng(seed)
    emu = DynamixelBusEmulator(
        config.ids,
        model=config.model or "XC330-M288",
        baudrate=config.baudrate,
        faults=FaultConfig.parse(faults, seed),
        return_delay_time=0,
        record=False,
    )
    lower, upper = config.lower, config.upper
    dead: dict[int, int] = {}  # id → cycle at which it comes back
    kills = flagged_dead = revives = flagged_revived = 0
    pending_flag: dict[int, int] = {}  # killed ids not yet seen in dead_ids → deadline cycle
    pending_revive: dict[int, float] = {}
    t0 = time.perf_counter()
    with emu:
        monitor = WireSafetyMonitor(config, emu)
        with DynamixelServoHand(config, port=emu.port) as hand:
            for k in range(n_targets):
                for i, back in list(dead.items()):
                    if k >= back:
                        emu.revive(i)
                        del dead[i]
                        revives += 1
                        pending_revive[i] = time.monotonic()
                if rng.random() < kill_rate and len(dead) < 2:
                    i = int(rng.choice([j for j in config.ids if j not in dead and j not in pending_revive]))
                    emu.kill(i)
                    dead[i] = k + int(rng.integers(*dead_cycles))
                    kills += 1
                    pending_flag[i] = k
                hand.send(random_target(rng, lower, upper, hand.command))
                hand.read()
                now_dead = set(hand.dead_ids)
                for i in list(pending_flag):
                    if i in now_dead:
                        flagged_dead += 1
                        del pending_flag[i]
                for i in list(pending_revive):
                    if i not in now_dead and i not in pending_flag:
                        flagged_revived += 1
                        del pending_revive[i]
            for i in list(dead):  # bring everyone back, then wait for the driver to notice
                emu.revive(i)
                revives += 1
                pending_revive[i] = time.monotonic()
            dead.clear()
            end = time.monotonic() + 5.0 + len(config.ids) * config.dead_retry_s
            while hand.dead_ids and time.monotonic() < end:
                hand.send(hand.command)
                hand.read()
            for i in list(pending_revive):
                if i not in hand.dead_ids:
                    flagged_revived += 1
                    del pending_revive[i]
            stats = hand.stats()
        elapsed = time.perf_counter() - t0
        torque_on = [i for i in config.ids if emu.get(i, "torque_enable")]
        emu_stats = emu.stats()
    injected = {
        "replies_dropped": emu_stats.get("replies_dropped", 0),
        "replies_corrupted": emu_stats.get("replies_corrupted", 0),
        "garbage_bursts": emu_stats.get("garbage_sent", 0),
        "replies_late": emu_stats.get("replies_late", 0),
        "servo_deaths": kills,
    }
    wire = monitor.report()
    return {
        "servo_targets": n_targets,
        "faults": faults,
        "faults_injected": int(sum(injected.values())),
        "faults_by_kind": injected,
        "comm_errors": stats["comm_errors"],
        "rx_timeouts": stats["rx_timeouts"],
        "rx_corrupt": stats["rx_corrupt"],
        "retries": stats["retries"],
        "read_fallbacks": stats["read_fallbacks"],
        "died": stats["died"],
        "revived": stats["revived"],
        "flagged": stats["comm_errors"] + stats["died"],
        "kills": kills,
        "kills_flagged_dead": flagged_dead,
        "kills_never_flagged": sorted(pending_flag),
        "returns": revives,
        "returns_flagged_revived": flagged_revived,
        "clipped": stats["clipped"],
        "step_capped": stats["step_capped"],
        "nonfinite_rejected": stats["nonfinite_rejected"],
        "goal_writes_on_wire": wire["goal_writes"],
        "unsafe_commands": wire["unsafe_commands"],
        "step_cap_violations": wire["step_cap_violations"],
        "violations": wire["violations"],
        "torque_left_on_after_exit": torque_on,
        "seconds": round(elapsed, 2),
    }
