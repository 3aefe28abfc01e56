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
        config: simulation settings (default :func:`sim.config.load_config` with
            ``hand.squeeze: flexion``, the grip the v1 synthesiser's kinematic grasps were made
            for: under the contact squeeze its can power grasps settle 77-112 mm or fail a
            direction, under flexion the first passes with 0.4 mm).
        frames: ``"last"``, ``"all"`` or a frame index (see :func:`sim.evaluate.select_frames`).
        min_rate: a frame passes when at least this fraction of the six directions succeeds;
            passed to :func:`sim.stability.six_direction_test`, which stops a frame's test once
            the directions left cannot reach it (and failing directions stop early under the
            settle criterion); the track's remaining frames are not tested once one fails.
    Returns:
        ``accept``; its result holds ``success`` (every tested frame passes), ``directions``
        (successful directions of the worst frame, k/6 as a fraction; a lower bound when its
        test stopped early), ``disp_mm`` (worst peak displacement over the directions run and
        the frames: from the settled pose under the settle criterion; inf when a run
        diverged), ``settle_disp_mm`` (worst settle displacement, None under ``"release"``),
        ``per_frame`` rates (of the frames tested) and ``steps`` (simulated steps in all).
    """
    cfg = load_config(overrides={"hand": {"squeeze": "flexion"}}) if config is None else config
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
        rates, disp, settle_disp, steps = [], 0.0, None, 0
        for state in states:
            res = six_direction_test(scene, state, min_rate=min_rate)
            rates.append(float(res["success_6dir"]))
            steps += res["steps"]
            for r in res["directions"].values():
                d = r["peak_disp_mm"]
                if not math.isnan(d):
                    disp = max(disp, d if math.isfinite(d) else math.inf)
            if res["settle"] is not None:
                settle_disp = max(settle_disp or 0.0, res["settle"]["settle_disp_mm"])
            if rates[-1] < min_rate - 1e-9:
                break  # the track already fails
        worst = min(rates)
        return {
            "success": bool(worst >= min_rate - 1e-9),
            "directions": worst,
            "disp_mm": disp,
            "settle_disp_mm": settle_disp,
            "per_frame": rates,
            "steps": steps,
        }

    return accept
