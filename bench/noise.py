"""Noise benchmark (docs/dataset.md): occlusion-test speed and both conditions' calibration.

    python bench/noise.py [--families can,sphere,banana,ellipsoid,fruit] [--grasps 3] [--seed 0]

Synthesises power grasps (:func:`gshoi.data.grasps.synthesize_grasps`, no simulator filter) of one
object per family, splits the grasps of the first objects (train, about 2/3) from the rest
(test), and prints one JSON object with:

* ``occlusion_ms``: per track, the segment tests camera → keypoint against the object mesh
  (:func:`gshoi.data.noise.track_occlusion`, libigl's AABB tree) at 40 and 90 frames, median
  over the tracks, and a brute-force numpy Möller–Trumbore over every triangle for scale;
* ``apply_ms``: :func:`gshoi.data.noise.apply_noise` with tracker noise, with and without the
  mesh (the occlusion term), 40 and 90 frames, median;
* ``tracker``: :func:`gshoi.data.noise.calibrate_tracker_scale` on the train tracks (target
  17.5 mm) and the calibrated model's MPJPE on the test tracks with fresh seeds;
* ``paper``: the pose PCA of the train tracks, :func:`gshoi.data.noise.calibrate_pose_std`
  (23 mm) and the calibrated model's MPJPE on the test tracks.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from gshoi.data.families import make_object
from gshoi.data.grasps import synthesize_grasps
from gshoi.data.noise import (
    Occluder,
    PosePCA,
    TrackerNoise,
    apply_noise,
    calibrate_pose_std,
    calibrate_tracker_scale,
    track_occlusion,
)
from gshoi.data.track import PoseTrack
from gshoi.hand import OpenHand


def _lengthen(track: PoseTrack, frames: int) -> PoseTrack:
    """The track played forward and back until it has ``frames`` frames."""
    n = len(track)
    idx = np.concatenate([np.arange(n), np.arange(n - 1, -1, -1)] * (frames // (2 * n) + 1))[:frames]
    return PoseTrack(
        track.global_orient[idx], track.finger_pose[idx], track.trans[idx], track.shape, track.keypoints[idx],
        object_id=track.object_id, fps=track.fps,
    )  # fmt: skip


def _brute_force_ms(track: PoseTrack, mesh, camera) -> float:
    """Möller–Trumbore of every segment against every triangle in numpy (no acceleration)."""
    tri = np.asarray(mesh.vertices)[np.asarray(mesh.faces)]  # [T, 3, 3]
    t0 = time.perf_counter()
    o = np.asarray(camera, dtype=np.float64)
    d = track.keypoints.reshape(-1, 3).astype(np.float64) - o  # [S, 3]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    hit = np.zeros(len(d), bool)
    for s in range(0, len(d), 64):
        p = np.cross(d[s : s + 64, None], e2[None])  # [s, T, 3]
        det = (e1[None] * p).sum(-1)
        inv = 1.0 / np.where(np.abs(det) < 1e-12, np.nan, det)
        tv = o - tri[:, 0]
        u = (tv[None] * p).sum(-1) * inv
        q = np.cross(tv, e1)
        v = (d[s : s + 64, None] * q[None]).sum(-1) * inv
        t = (e2 * q).sum(-1)[None] * inv
        hit[s : s + 64] = ((u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < 1)).any(1)
    return (time.perf_counter() - t0) * 1e3


def _median_ms(fn, reps: int = 3) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) * 1e3


def _mpjpe(pairs) -> float:
    err = [np.linalg.norm(a.keypoints - b.keypoints, axis=-1) for a, b in pairs]
    return float(np.concatenate([e.reshape(-1) for e in err]).mean() * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--families", default="can,sphere,banana,ellipsoid,fruit")
    ap.add_argument("--grasps", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    hand = OpenHand()
    tracks, meshes, owner = [], [], []
    t0 = time.perf_counter()
    for i, fam in enumerate(args.families.split(",")):
        mesh = make_object(fam, args.seed)
        occ = Occluder.of(mesh)
        for g in synthesize_grasps(
            hand, mesh, args.grasps, seed=args.seed + 1, kinds=["power"], object_id=fam
        ):
            tracks.append(g.track)
            meshes.append((mesh, occ))
            owner.append(i)
    synth_s = time.perf_counter() - t0
    n_obj = max(owner) + 1
    train = [k for k, o in enumerate(owner) if o < max(1, round(2 * n_obj / 3))]
    test = [k for k in range(len(tracks)) if k not in train]
    model = TrackerNoise()
    occl: dict[str, dict[str, float]] = {}
    apply: dict[str, dict[str, float]] = {}
    for F in (40, 90):
        long = [_lengthen(t, F) for t in tracks]
        occl[str(F)] = {
            "igl_aabb": statistics.median(
                _median_ms(lambda t=t, m=m: track_occlusion(t, model, m[1]))
                for t, m in zip(long, meshes, strict=True)
            ),
            "numpy_brute_force": statistics.median(
                _brute_force_ms(t, m[0], model.camera) for t, m in zip(long[:3], meshes[:3], strict=True)
            ),
        }
        apply[str(F)] = {
            "with_mesh": statistics.median(
                _median_ms(lambda t=t, m=m: apply_noise(t, model, 0, mesh=m[1]))
                for t, m in zip(long, meshes, strict=True)
            ),
            "without_mesh": statistics.median(_median_ms(lambda t=t: apply_noise(t, model, 0)) for t in long),
        }
    t0 = time.perf_counter()
    cal = calibrate_tracker_scale(
        [tracks[k] for k in train], meshes=[meshes[k][1] for k in train], seed=args.seed
    )
    cal_s = time.perf_counter() - t0
    noise = cal.noise()
    test_pairs = [(apply_noise(tracks[k], noise, 1000 + k, mesh=meshes[k][1]), tracks[k]) for k in test]
    occluded = [apply_noise(tracks[k], noise, 0, mesh=meshes[k][1]).extras["occluded"].mean() for k in test]
    pca = PosePCA.fit(np.concatenate([tracks[k].finger_pose for k in train]), 24)
    pcal = calibrate_pose_std(torch.cat([tracks[k].pose for k in train]), pca, seed=args.seed)
    paper = pcal.noise(pca)
    paper_pairs = [(apply_noise(tracks[k], paper, 2000 + k), tracks[k]) for k in test]
    out = {
        "objects": args.families.split(","),
        "tracks": {"train": len(train), "test": len(test), "frames": len(tracks[0])},
        "mesh_faces": sorted({len(m[0].faces) for m in meshes}),
        "grasp_synthesis_s": round(synth_s, 1),
        "camera": list(model.camera),
        "occlusion_ms": occl,
        "apply_ms": apply,
        "tracker": {
            "target_mm": 17.5, "scale": cal.scale, "calibration_mpjpe_mm": cal.mpjpe_mm,
            "validation_mpjpe_mm": cal.validation_mpjpe_mm, "scale_1_mpjpe_mm": cal.nominal_mpjpe_mm,
            "drops_only_mpjpe_mm": cal.floor_mpjpe_mm, "train_occluded_fraction": cal.occluded_fraction,
            "test_occluded_fraction": float(np.mean(occluded)), "test_mpjpe_mm": _mpjpe(test_pairs),
            "calibration_s": round(cal_s, 2),
        },
        "paper": {
            "target_mm": 23.0, "pose_std": pcal.pose_std, "calibration_mpjpe_mm": pcal.mpjpe_mm,
            "validation_mpjpe_mm": pcal.validation_mpjpe_mm, "test_mpjpe_mm": _mpjpe(paper_pairs),
        },
    }  # fmt: skip
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
