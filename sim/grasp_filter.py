"""The MuJoCo six-direction test as an ``accept`` callback for :func:`gshoi.data.grasps.synthesize_grasps`.

``gshoi/`` must not import ``sim/``, so the dataset builder injects this filter. The scene
(hand capsules + the object's convex pieces) is compiled once per (mesh, hand) and reused
for every candidate track; CoACD pieces come from :mod:`sim.objects`' cache.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np

from sim.config import SimConfig, load_config
from sim.evaluate import select_frames
from sim.objects import load_object
from sim.scene import build_scene, frame_states
from sim.stability import six_direction_test

log = logging.getLogger(__name__)


def six_direction_filter(
    mesh, hand, *, config: SimConfig | None = None, frames: str | int = "last", min_rate: float = 1.0
) -> Callable:
    """A callable ``accept(track) -> dict`` running the six-direction test on ``frames`` of a track.

    Args:
        mesh: the object (Trimesh, path or built-in name) in the track's object frame.
        hand: the hand model the tracks are made with.
        config: simulation settings (default :func:`sim.config.load_config`).
        frames: ``"last"``, ``"all"`` or a frame index (see :func:`sim.evaluate.select_frames`).
        min_rate: a frame passes when at least this fraction of the six directions succeeds.
    Returns:
        ``accept``; its result holds ``success`` (every tested frame passes), ``directions``
        (successful directions of the worst frame, k/6 as a fraction), ``disp_mm`` (worst
        displacement over directions and frames) and ``per_frame`` rates.
    """
    cfg = load_config() if config is None else config
    asset = load_object(mesh, cfg.object)
    scenes: dict[bytes, object] = {}

    def scene_for(shape: np.ndarray):
        key = np.asarray(shape, np.float32).tobytes()
        if key not in scenes:
            scenes[key] = build_scene(hand, asset, shape, cfg)
        return scenes[key]

    def accept(track) -> dict:
        scene = scene_for(track.shape)
        idx = select_frames(len(track), frames)
        states = frame_states(hand, track.pose.numpy()[idx], track.trans[idx], track.shape)
        rates, disp = [], 0.0
        for state in states:
            res = six_direction_test(scene, state)
            rates.append(float(res["success_6dir"]))
            d = max(r["disp_mm"] for r in res["directions"].values())
            disp = max(disp, d if math.isfinite(d) else math.inf)
        worst = min(rates)
        return {
            "success": bool(worst >= min_rate - 1e-9),
            "directions": worst,
            "disp_mm": disp,
            "per_frame": rates,
        }

    return accept
