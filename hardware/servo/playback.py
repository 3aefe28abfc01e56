"""Stream a pose track to a servo hand (``gshoi servo play``): retarget, map joints, pace, report.

Each frame of a :class:`gshoi.data.track.PoseTrack` is retargeted to LEAP joint angles
(:class:`hardware.retarget.LeapRetargeter`, or a rough Euler-angle fallback where that cannot be
built), mapped to the hand config's joints through each joint's ``source``/``source_scale``, sent
at a fixed rate and read back; the returned stats say how closely the hand followed.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gshoi.errors import GshoiError
from hardware.constants import LEAP_JOINT_NAMES

from .config import ServoConfig, load_servo_config
from .factory import open_servo

if TYPE_CHECKING:
    from gshoi.data.track import PoseTrack

log = logging.getLogger(__name__)


def _fallback_retarget_euler(track: PoseTrack) -> np.ndarray:
    """PRIVATE FALLBACK (used only when hardware.retarget.LeapRetargeter is unavailable): the human
    pose's bone-local Euler angles mapped joint by joint, [F, 16] in LEAP_JOINT_NAMES order:
    flexion (z) → MCP/PIP/DIP flexion, abduction (y) → abd; thumb CMC abduction → cmc, CMC twist
    → axl, MCP/IP flexion → mcp/ipl. No kinematic matching: a rough dry-run stand-in."""
    import torch

    from gshoi.geometry import axis_angle_to_matrix, matrix_to_euler
    from gshoi.hand.topology import EULER_CONVENTION, MANO_JOINT_NAMES

    eul = matrix_to_euler(
        axis_angle_to_matrix(torch.from_numpy(track.finger_pose).double()), EULER_CONVENTION
    )
    e = eul.numpy()  # [F, 15, 3] (twist x, abduction y, flexion z), MANO joints 1…15
    k = {n: i - 1 for i, n in enumerate(MANO_JOINT_NAMES) if i}
    cols = []
    for f in ("index", "middle", "ring"):
        cols += [
            e[:, k[f"{f}_mcp"], 1],
            e[:, k[f"{f}_mcp"], 2],
            e[:, k[f"{f}_pip"], 2],
            e[:, k[f"{f}_dip"], 2],
        ]
    cols += [
        e[:, k["thumb_cmc"], 1],
        e[:, k["thumb_cmc"], 0],
        e[:, k["thumb_mcp"], 2],
        e[:, k["thumb_ip"], 2],
    ]
    return np.stack(cols, axis=1)


def retarget_track(track: PoseTrack, kind: str = "auto") -> tuple[np.ndarray, str, float]:
    """LEAP joint angles [F, 16] for every frame, the retargeter's name and its rate (Hz)."""
    t0 = time.perf_counter()
    if kind in ("auto", "leap"):
        try:
            from hardware.retarget import LeapRetargeter
        except ImportError as exc:
            if kind == "leap":
                raise GshoiError(f"hardware.retarget.LeapRetargeter is not importable ({exc})") from exc
            log.warning(
                "hardware.retarget.LeapRetargeter unavailable (%s): using the Euler fallback mapping", exc
            )
        else:
            try:
                rt = LeapRetargeter()
            except Exception as exc:  # the retargeter exists but cannot be built
                if kind == "leap":
                    raise
                log.warning("LeapRetargeter() failed (%r): using the Euler fallback mapping", exc)
            else:
                q = np.stack([rt.retarget(kp, side=track.side) for kp in track.keypoints])
                return q, "LeapRetargeter", len(track) / max(time.perf_counter() - t0, 1e-9)
    q = _fallback_retarget_euler(track)
    return q, "fallback_euler", len(track) / max(time.perf_counter() - t0, 1e-9)


def leap_to_config(q_leap: np.ndarray, config: ServoConfig) -> np.ndarray:
    """[F, 16] LEAP joint angles → [F, J] in the config's joint order via each joint's ``source``."""
    cols = []
    for j in config.joints:
        src = j.source or j.name
        if src not in LEAP_JOINT_NAMES:
            raise GshoiError(
                f"{config.source}: joint {j.name!r} has no LEAP source; "
                f"set 'source:' to one of {list(LEAP_JOINT_NAMES)}"
            )
        cols.append(q_leap[:, LEAP_JOINT_NAMES.index(src)] * j.source_scale)
    return np.stack(cols, axis=1)


def play_track(
    servo: str,
    config_path: str | Path,
    track_path: str | Path,
    *,
    rate: float | None = None,
    loops: int = 1,
    retargeter: str = "auto",
    progress: bool = False,
    make_plant=None,
) -> dict:
    """Retarget a pose track and stream it to a servo hand at ``rate`` Hz; returns the stats.
    ``make_plant``: builds the simulated hand for ``servo="sim"`` (see :func:`open_servo`)."""
    from tqdm import tqdm

    from gshoi.data.track import PoseTrack

    track = PoseTrack.load(track_path)
    config = load_servo_config(config_path)
    rate = float(rate or track.fps)
    if not (rate > 0 and np.isfinite(rate)):
        raise GshoiError(f"--rate must be positive, got {rate}")
    if loops < 1:
        raise GshoiError(f"--loops must be at least 1, got {loops}")
    q_leap, rt_name, rt_hz = retarget_track(track, retargeter)
    commands = np.tile(leap_to_config(q_leap, config), (loops, 1))
    period = 1.0 / rate
    err_sum, err_max, n_read = 0.0, 0.0, 0
    with open_servo(servo, config, make_plant=make_plant) as hand:
        t0 = time.perf_counter()
        for k, q in enumerate(tqdm(commands, desc="play", unit="frame", disable=not progress)):
            sent = hand.send(q)
            state = hand.read()
            alive = state.alive if state.alive is not None else np.ones(len(sent), dtype=bool)
            if alive.any():
                e = np.abs(state.position - sent)[alive]
                err_sum, err_max, n_read = err_sum + float(e.mean()), max(err_max, float(e.max())), n_read + 1
            wait = t0 + (k + 1) * period - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        elapsed = time.perf_counter() - t0
        s = hand.stats()
    return {
        "servo": servo,
        "config": str(config_path),
        "track": str(track_path),
        "frames": len(commands),
        "loops": loops,
        "rate_hz": rate,
        "achieved_hz": round(len(commands) / elapsed, 2) if elapsed > 0 else 0.0,
        "duration_s": round(elapsed, 3),
        "retargeter": rt_name,
        "retarget_hz": round(rt_hz, 1),
        "commands": s["commands"],
        "clipped": s["clipped"],
        "step_capped": s["step_capped"],
        "nonfinite_rejected": s["nonfinite_rejected"],
        "comm_errors": s.get("comm_errors", 0),
        "retries": s.get("retries", 0),
        "dead_ids": s.get("dead_ids", []),
        "tracking_error_rad": {"mean": round(err_sum / max(n_read, 1), 5), "max": round(err_max, 5)},
        "servo_stats": s,
    }
