"""Evaluate a pose track against an object: the library form of ``gshoi sim eval``.

The benchmark's batch form over a dataset calls :func:`evaluate_track` once per sequence.
"""

from __future__ import annotations

import logging
from pathlib import Path

from gshoi.errors import GshoiError
from gshoi.io import json_safe
from sim.config import SimConfig, load_config
from sim.objects import ObjectAsset, load_object
from sim.scene import build_scene, frame_states
from sim.stability import aggregate, evaluate_frames

log = logging.getLogger(__name__)


def select_frames(n: int, which: str | int) -> list[int]:
    """Frame indices of an ``n``-frame track: ``all``, ``last`` or an index K (negative: from the end)."""
    if n == 0:
        raise GshoiError("the pose track has no frames")
    if which == "all":
        return list(range(n))
    if which == "last":
        return [n - 1]
    try:
        k = int(which)
    except (TypeError, ValueError):
        raise GshoiError(f"--frames must be 'all', 'last' or a frame index, got {which!r}") from None
    if not -n <= k < n:
        raise GshoiError(f"--frames {k} is outside the track's {n} frames (0…{n - 1})")
    return [k % n]


def hand_for_track(track, model: str | None = None):
    """The hand model a track was made with: OpenHand, or ManoHand from ``model`` (a MANO .pkl)."""
    from gshoi.hand import load_hand

    spec = model or ("openhand" if track.hand_model in ("openhand", "builtin", "") else None)
    if spec is None:
        raise GshoiError(
            f"the track was made with hand model {track.hand_model!r}: pass its model file with --model"
        )
    hand = load_hand(spec, track.side)
    if len(track.shape) != hand.shape_dim:
        raise GshoiError(
            f"the track's shape has {len(track.shape)} values but hand model {hand.name!r} takes "
            f"{hand.shape_dim}; pass the model the track was made with (--model)"
        )
    return hand


def evaluate_track(
    track,
    obj: str | Path | ObjectAsset,
    *,
    hand=None,
    frames: str | int = "all",
    workers: int = 1,
    config: SimConfig | None = None,
    progress: bool = True,
) -> dict:
    """Physical checks of the chosen frames of ``track`` (a PoseTrack) with object ``obj``.

    Returns the report: per-frame metrics (``frames``), their ``aggregate`` (mean/std/max),
    ``counts``, the object summary and the settings that produced them (JSON-safe).
    """
    if workers < 1:
        raise GshoiError(f"--workers must be at least 1, got {workers}")
    cfg = load_config() if config is None else config
    hand = hand_for_track(track) if hand is None else hand
    idx = select_frames(len(track), frames)
    asset = obj if isinstance(obj, ObjectAsset) else load_object(obj, cfg.object)
    scene = build_scene(hand, asset, track.shape, cfg)
    pose = track.pose.numpy()[idx]
    states = frame_states(hand, pose, track.trans[idx], track.shape)
    per_frame = evaluate_frames(scene, states, indices=idx, workers=workers, progress=progress)
    summary = aggregate(per_frame, scene)
    report = {
        "object": asset.summary(),
        "hand_model": getattr(hand, "name", "?"),
        "side": hand.side,
        "frames_evaluated": len(idx),
        "frames": per_frame,
        **summary,
        "settings": {
            "criterion": cfg.stability.criterion,
            "settle_s": cfg.stability.settle_s,
            "max_settle_disp_mm": cfg.stability.max_settle_disp_mm,
            "contact_grace_s": cfg.stability.contact_grace_s,
            "duration_s": cfg.stability.duration_s,
            "gravity": cfg.stability.gravity,
            "success_disp_mm": cfg.stability.success_disp_mm,
            "contact_dist_mm": cfg.stability.contact_dist_mm,
            "voxel_pitch_mm": cfg.penetration.voxel_pitch_mm,
            "object_density": cfg.object.density,
            "friction": list(cfg.physics.friction),
            "squeeze_rad": cfg.hand.squeeze_rad,
            "timestep": cfg.physics.timestep,
            "sim_disp": "object centre-of-mass displacement after duration_s under gravity -z (mm), "
            "from the settled pose (criterion settle) or the release pose (criterion release)",
            "pen_mean": "mean over penetrating hand-object contacts at the initial pose (mm)",
        },
    }
    return json_safe(report)


def track_sim_metrics(track, mesh_path: Path, frames: str, *, workers: int = 1) -> dict:
    """MuJoCo metrics of a track's chosen frames (means over them).

    ``sim_disp_mm``: object displacement under gravity −z; ``success_6dir``: fraction of the
    six gravity directions that hold; ``sim_all6``: fraction of frames where all six hold.
    """
    rep = evaluate_track(track, mesh_path, frames=frames, workers=workers, progress=False)
    agg, counts = rep["aggregate"], rep["counts"]
    return {
        "sim_disp_mm": agg["sim_disp_mm"]["mean"],
        "success_6dir": agg["success_6dir"]["mean"],
        "sim_all6": counts["all_six_succeed"] / max(1, counts["frames"]),
    }


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def print_table(report: dict, out=None) -> None:
    """Print a report of :func:`evaluate_track` as a per-frame table plus the aggregate row."""
    import sys

    out = out or sys.stdout
    head = (
        f"{'frame':>6} {'sim_disp_mm':>12} {'success_6dir':>13} {'pen_max_mm':>11} {'pen_mean_mm':>12} "
        f"{'iv_cm3':>8}"
    )
    print(head, file=out)
    for f in report["frames"]:
        six = f["success_6dir"]
        print(
            f"{f['frame']:>6} {_fmt(f['sim_disp_mm'], '12.2f')} {round(6 * six):>9d}/6  "
            f"{_fmt(f['pen_max_mm'], '11.2f')} {_fmt(f['pen_mean_mm'], '12.2f')} {_fmt(f['iv_cm3'], '8.3f')}",
            file=out,
        )
    a = report["aggregate"]
    print("-" * len(head), file=out)
    print(
        f"{'mean':>6} {_fmt(a['sim_disp_mm']['mean'], '12.2f')} {_fmt(a['success_6dir']['mean'], '13.3f')} "
        f"{_fmt(a['pen_max_mm']['mean'], '11.2f')} {_fmt(a['pen_mean_mm']['mean'], '12.2f')} "
        f"{_fmt(a['iv_cm3']['mean'], '8.3f')}",
        file=out,
    )
    c = report["counts"]
    print(
        f"{c['frames']} frame(s); all six directions held in {c['all_six_succeed']}; "
        f"diverged {c['diverged']}; object {report['object']['name']} "
        f"({report['object']['mass_kg'] * 1e3:.0f} g, {report['object']['hulls']} convex piece(s))",
        file=out,
    )
