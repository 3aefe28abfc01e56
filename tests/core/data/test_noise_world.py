"""Noise in the world frame (moving objects), the tracker's occlusion term and its calibration."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from gshoi import geometry as geo
from gshoi.data.noise import (
    DEFAULT_CAMERA,
    PaperNoise,
    PosePCA,
    TrackerNoise,
    apply_noise,
    calibrate_tracker_scale,
    noise_from_dict,
    occluded_keypoints,
    sample_grasp_like_poses,
)
from gshoi.data.noise_tracker import _FINGER_KEYPOINTS, _tracker
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.hand import named_pose
from gshoi.hand.topology import FINGER_JOINTS, FINGERS

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

REFERENCE = Path(__file__).parents[2] / "data" / "noise" / "noise_v1_reference.npz"
HAND_KEYS = ("global_orient", "finger_pose", "trans", "shape", "keypoints")
_QUIET = dict(
    trans_jitter_std=0.0, rot_jitter_std=0.0, finger_jitter_std=0.0, bias_std=0.0, scale_std=0.0,
    bone_length_std=0.0, keypoint_std=0.0, drop_rate=0.0, occluded_jitter_std=0.0, occluded_drift_std=0.0,
    occluded_keypoint_std=0.0, clamp_to_limits=False,
)  # fmt: skip


@pytest.fixture(scope="module")
def pca() -> PosePCA:
    return PosePCA.fit(sample_grasp_like_poses(1000, seed=0)[:, 1:])


def _rotz(angles) -> np.ndarray:
    """[F] angles → axis-angle [F, 3] about z (angles wrapped to (−π, π])."""
    a = np.angle(np.exp(1j * np.asarray(angles, dtype=np.float64)))
    return np.stack([np.zeros_like(a), np.zeros_like(a), a], 1)


def _in_object_frame(hand, world: PoseTrack, rot: np.ndarray, trans: np.ndarray) -> PoseTrack:
    """The same world hand as ``world`` (object pose zero) beside an object at pose (rot, trans)."""
    R = geo.axis_angle_to_matrix(torch.from_numpy(rot.astype(np.float64))).numpy()
    Rw = geo.axis_angle_to_matrix(torch.from_numpy(world.global_orient.astype(np.float64))).numpy()
    go = geo.matrix_to_axis_angle(torch.from_numpy(np.einsum("fji,fjk->fik", R, Rw))).numpy()
    root = hand.rest_keypoints(torch.from_numpy(world.shape)).double().numpy()[0]
    t = np.einsum("fji,fj->fi", R, root + world.trans - trans) - root
    pose = torch.from_numpy(np.concatenate([go[:, None], world.finger_pose], 1)).float()
    return PoseTrack.from_pose(
        hand, pose, torch.from_numpy(t).float(), object_rot=rot, object_trans=trans, fps=world.fps
    )


def _world_hand(hand, F: int, seed: int = 1) -> PoseTrack:
    pose = sample_grasp_like_poses(F, seed=seed)
    trans = torch.linspace(0.0, 0.05, F)[:, None].repeat(1, 3) + 0.1
    return PoseTrack.from_pose(hand, pose, trans)


def _moving_pose(F: int) -> tuple[np.ndarray, np.ndarray]:
    """An object that turns about a tilted axis and slides: a rotation and a translation per frame."""
    f = np.arange(F, dtype=np.float64)
    axis = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    rot = axis[None] * (0.15 * f)[:, None]
    trans = np.stack([0.004 * f, 0.02 * np.sin(0.2 * f), 0.001 * f], 1)
    return rot.astype(np.float32), trans.astype(np.float32)


# -- a static object at the world origin keeps its noise ------------------------------------------
def test_zero_object_pose_gives_the_version_1_noise_bit_for_bit():
    """``noise_v1_reference.npz``: tracks and outputs written by gshoi.data.noise at commit b9c567e
    (before the world frame): a 30-frame track, paper noise (std 0.3 on a stored PCA) and tracker
    noise with and without 20 % drops (clamp_to_limits off, so later joint-limit edits cannot
    change it), all at seed 1234. Today's code must reproduce every array exactly."""
    ref = np.load(REFERENCE)
    pca = PosePCA(ref["pca_mean"], ref["pca_components"], ref["pca_explained_variance"],
                  float(ref["pca_total_variance"]), int(ref["pca_n_samples"]))  # fmt: skip
    gt = PoseTrack(*(ref[f"gt_{k}"] for k in HAND_KEYS), object_id="obj")
    gt0 = PoseTrack(*(ref[f"gt_{k}"] for k in HAND_KEYS), object_id="obj",
                    object_rot=np.zeros((30, 3)), object_trans=np.zeros((30, 3)))  # fmt: skip
    assert gt0.static and np.all(gt0.object_rot == 0)
    models = {
        "paper": PaperNoise(pose_std=0.3, pca=pca),
        "tracker": TrackerNoise(clamp_to_limits=False),
        "drops": TrackerNoise(drop_rate=0.2, drop_burst=3.0, clamp_to_limits=False),
    }
    for name, model in models.items():
        for track in (gt, gt0):
            out = apply_noise(track, model, seed=1234)
            for k in HAND_KEYS:
                np.testing.assert_array_equal(getattr(out, k), ref[f"{name}_{k}"], err_msg=f"{name} {k}")
            extras = sorted(k[len(name) + 7 :] for k in ref.files if k.startswith(f"{name}_extra_"))
            assert sorted(out.extras) == extras
            for k in extras:
                np.testing.assert_array_equal(out.extras[k], ref[f"{name}_extra_{k}"], err_msg=f"{name} {k}")


# -- moving objects: the noise lives in the world -------------------------------------------------
@pytest.mark.parametrize("kind", ["paper", "tracker"])
def test_world_frame_noise_does_not_depend_on_the_object_pose(hand, pca, kind):
    """The same world hand next to a static object at the origin and next to a moving one, same seed:
    the noisy hands coincide in the world (rigid noise drawn in the world and mapped back exactly;
    a frozen tracker frame keeps its world pose while the object moves on)."""
    F = 40
    world = _world_hand(hand, F)
    rot, trans = _moving_pose(F)
    moving = _in_object_frame(hand, world, rot, trans)
    np.testing.assert_allclose(moving.world_keypoints(), world.keypoints, atol=2e-6)
    model = (
        PaperNoise(pose_std=0.3, pca=pca) if kind == "paper" else TrackerNoise(drop_rate=0.3, drop_burst=3)
    )
    a, b = apply_noise(world, model, seed=5), apply_noise(moving, model, seed=5)
    assert np.abs(a.keypoints - world.keypoints).max() > 5e-3  # the noise is there
    np.testing.assert_allclose(b.world_keypoints(), a.keypoints, atol=1e-5)
    np.testing.assert_array_equal(b.object_rot, moving.object_rot)
    if kind == "tracker":
        assert a.extras["dropped"].sum() >= 5 and not np.any(a.extras["dropped"] != b.extras["dropped"])
        np.testing.assert_allclose(
            b.to_world(b.extras["observed_keypoints"]), a.extras["observed_keypoints"], atol=1e-5
        )
        # A frozen frame stands still in the world, not on the moving object.
        held = np.flatnonzero(b.extras["dropped"])
        np.testing.assert_allclose(b.world_keypoints()[held], b.world_keypoints()[held - 1], atol=1e-5)
        assert np.abs(b.keypoints[held] - b.keypoints[held - 1]).max() > 5e-3


def _wrist_world_offset(noisy: PoseTrack, gt: PoseTrack) -> np.ndarray:
    return noisy.world_keypoints()[:, 0].astype(np.float64) - gt.world_keypoints()[:, 0]


def _lag_cov(x: np.ndarray, lag: int) -> np.ndarray:
    x = x - x.mean(0)
    return (x[lag:].T @ x[: len(x) - lag]) / (len(x) - lag)


def test_world_frame_translation_noise_covariance_ignores_the_object_rotation(hand):
    """AR(1) wrist jitter, measured in the world over 6000 frames: its covariance and its lag-1
    covariance are σ²I and ρσ²I with the object unrotated, turned 90° (static) and spinning 90°
    per frame. Noise drawn in the object frame would show the spin in the lag-1 covariance
    (x and y swapped every frame: ≈ 0 on the diagonal)."""
    F, sigma = 6000, 0.004
    model = TrackerNoise(**{**_QUIET, "trans_jitter_std": sigma})
    rho = model.rho(30.0)
    pose = named_pose(hand, "grasp", torch.tensor([0.3, -0.2, 0.5])).expand(F, 16, 3).clone()
    world = PoseTrack.from_pose(hand, pose, torch.full((F, 3), 0.1))
    cases = {
        "unrotated": (np.zeros((F, 3), np.float32), 1),
        "turned 90": (_rotz(np.full(F, np.pi / 2)).astype(np.float32), 2),
        "spinning": (_rotz(np.arange(F) * np.pi / 2).astype(np.float32), 3),
    }
    for name, (rot, seed) in cases.items():
        gt = _in_object_frame(hand, world, rot, np.zeros((F, 3), np.float32))
        w = _wrist_world_offset(apply_noise(gt, model, seed=seed), gt)
        tol = 0.12 * sigma**2  # ≈ 5 standard errors of an entry at this length and ρ
        np.testing.assert_allclose(_lag_cov(w, 0), sigma**2 * np.eye(3), atol=tol, err_msg=name)
        np.testing.assert_allclose(_lag_cov(w, 1), rho * sigma**2 * np.eye(3), atol=tol, err_msg=name)


# -- occlusion -----------------------------------------------------------------------------------
def _box() -> trimesh.Trimesh:
    """A 10 cm cube resting on the table (z = 0) at the origin."""
    return trimesh.creation.box(
        extents=(0.1, 0.1, 0.1), transform=trimesh.transformations.translation_matrix([0, 0, 0.05])
    )


def _segment_hits_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Slab test: does the segment a → b [N, 3] meet the axis-aligned box [lo, hi]?"""
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - a) / d, (hi - a) / d
    tmin = np.nanmax(np.minimum(t0, t1), axis=1).clip(0.0, None)
    tmax = np.nanmin(np.maximum(t0, t1), axis=1).clip(None, 1.0)
    return tmin <= tmax


def test_occlusion_of_points_behind_a_box():
    box, cam = _box(), np.asarray(DEFAULT_CAMERA)
    centre = np.array([0.0, 0.0, 0.05])
    behind = cam + 1.4 * (centre - cam)  # on the line of sight, past the far face
    front = cam + 0.7 * (centre - cam)  # between the camera and the box
    side = centre + np.array([0.15, 0.0, 0.0])
    near_face = np.array([0.0, -0.048, 0.05])  # 2 mm inside the face turned to the camera
    far_face = np.array([0.0, 0.052, 0.02])  # 2 mm beyond the far face, seen through the box
    pts = np.stack([behind, front, side, near_face, far_face])[None]
    np.testing.assert_array_equal(occluded_keypoints(pts, cam, box), [[True, False, False, False, True]])
    np.testing.assert_array_equal(occluded_keypoints(pts, cam, box, margin=0.0)[0, 3], True)
    # Random points against the analytic slab test (margin 0: any crossing counts).
    rng = np.random.default_rng(0)
    p = rng.uniform([-0.2, -0.2, -0.05], [0.2, 0.25, 0.2], (4000, 3))
    got = occluded_keypoints(p.reshape(200, 20, 3), cam, box, margin=0.0).reshape(-1)
    want = _segment_hits_box(
        np.broadcast_to(cam, p.shape), p, np.array([-0.05, -0.05, 0]), np.array([0.05, 0.05, 0.1])
    )
    assert 0.03 < want.mean() < 0.6
    np.testing.assert_array_equal(got, want)


def test_occlusion_mask_of_a_moving_object_is_the_world_line_of_sight(hand):
    """extras["occluded"] against an independent route: the mesh moved into the world per frame and
    the fixed camera's segments tested there."""
    F = 24
    world = _world_hand(hand, F, seed=4)
    world = PoseTrack.from_pose(
        hand, world.pose, torch.from_numpy(world.trans - world.keypoints[:, :1].mean(1) + [0.0, 0.08, 0.05])
    )
    rot = _rotz(np.linspace(0.0, np.pi, F)).astype(np.float32)
    trans = np.stack([np.linspace(-0.05, 0.05, F), np.zeros(F), np.zeros(F)], 1).astype(np.float32)
    moving = _in_object_frame(hand, world, rot, trans)
    box = _box()
    out = apply_noise(moving, TrackerNoise(), seed=0, mesh=box)
    occ = out.extras["occluded"]
    assert occ.shape == (F, 21) and occ.dtype == bool and 0 < occ.mean() < 1
    R = geo.axis_angle_to_matrix(torch.from_numpy(rot.astype(np.float64))).numpy()
    kw = moving.world_keypoints()
    for f in range(F):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R[f], trans[f]
        moved = box.copy().apply_transform(T)
        want = occluded_keypoints(
            kw[f : f + 1], DEFAULT_CAMERA, moved, margin=TrackerNoise().occlusion_margin
        )
        np.testing.assert_array_equal(occ[f], want[0])
    assert "occluded" not in apply_noise(moving, TrackerNoise(), seed=0).extras  # no mesh: no term


def test_hidden_fingers_get_the_occlusion_errors(hand):
    """Given an occlusion mask (index and middle hidden, thumb hidden from frame 20): AR(1) flexion
    jitter of the stated std only on hidden fingers, the drift's first-order approach to its
    offset, and extra observed-keypoint noise on occluded keypoints only."""
    F = 60
    gt = PoseTrack.from_pose(
        hand, named_pose(hand, "grasp").expand(F, 16, 3).clone(), torch.full((F, 3), 0.1)
    )
    occ = np.zeros((F, 21), bool)
    occ[:, _FINGER_KEYPOINTS[1] | _FINGER_KEYPOINTS[2]] = True  # index, middle: every frame
    occ[20:, 4] = True  # the thumb tip from frame 20 on
    e0 = hand.pose_to_euler(gt.pose.double()).numpy()

    def flex_err(model, seed):
        out = _tracker(gt, model, seed, hand, occ)
        return (hand.pose_to_euler(out.pose.double()).numpy() - e0)[..., 2], out

    joints = {f: np.asarray(FINGER_JOINTS[f]) - 1 for f in FINGERS}
    jit = TrackerNoise(**{**_QUIET, "occluded_jitter_std": 0.1})
    errs = np.stack([flex_err(jit, s)[0] for s in range(60)])  # [seeds, F, 15]
    assert errs[:, :, joints["index"]].std() == pytest.approx(0.1, rel=0.1)
    assert errs[:, :, joints["middle"]].std() == pytest.approx(0.1, rel=0.1)
    assert np.abs(errs[:, :20, joints["thumb"]]).max() < 1e-5  # seen until frame 20
    assert errs[:, 20:, joints["thumb"]].std() > 0.05
    assert np.abs(errs[:, :, np.r_[joints["ring"], joints["pinky"]]]).max() < 1e-5
    drift = TrackerNoise(**{**_QUIET, "occluded_drift_std": 0.2}, occluded_drift_tau=0.3)
    a = math.exp(-1 / (30 * 0.3))
    offsets = []
    for s in range(120):
        e, _ = flex_err(drift, s)
        b = e[-1, joints["index"][0]] / (1 - a**F)  # the episode's offset
        np.testing.assert_allclose(
            e[:, joints["index"]], (b * (1 - a ** np.arange(1, F + 1)))[:, None].repeat(3, 1), atol=2e-5
        )
        offsets.append(b)
    assert np.std(offsets) == pytest.approx(0.2, rel=0.15)
    kp = TrackerNoise(**{**_QUIET, "keypoint_std": 0.002, "occluded_keypoint_std": 0.006})
    _, out = flex_err(kp, 3)
    d = out.extras["observed_keypoints"] - out.keypoints
    assert d[occ].std() == pytest.approx(math.hypot(0.002, 0.006), rel=0.08)
    assert d[~occ].std() == pytest.approx(0.002, rel=0.08)
    np.testing.assert_array_equal(out.extras["occluded"], occ)


def test_tracker_model_scaling_and_serialisation():
    m = TrackerNoise()
    s = m.scaled(2.0)
    for k in TrackerNoise.SCALED:
        assert getattr(s, k) == pytest.approx(2 * getattr(m, k))
    for k in (
        "drop_rate",
        "jitter_tau",
        "camera",
        "occlusion_margin",
        "occluded_drift_tau",
        "off_axis_ratio",
    ):
        assert getattr(s, k) == getattr(m, k)
    back = noise_from_dict(s.to_dict())
    assert back == s and isinstance(back.camera, tuple)
    with pytest.raises(GshoiError, match="camera"):
        TrackerNoise(camera=(0.0, 1.0))
    with pytest.raises(GshoiError, match="factor"):
        m.scaled(-1.0)


# -- calibration ---------------------------------------------------------------------------------
def _grasp_like_tracks(hand, n: int, frames: int, seed: int) -> list[PoseTrack]:
    """Tracks that blend two grasp-like poses over time, the hand's keypoints around a 4 cm ball."""
    rng = np.random.default_rng(seed)
    poses = sample_grasp_like_poses(2 * n, seed=seed).double()
    w = torch.linspace(0.0, 1.0, frames, dtype=torch.float64)[:, None, None]
    out = []
    for i in range(n):
        e = (1 - w) * hand.pose_to_euler(poses[2 * i]) + w * hand.pose_to_euler(poses[2 * i + 1])
        pose = hand.euler_to_pose(e, poses[2 * i, 0].expand(frames, 3)).float()
        kp0 = hand(pose[:1], torch.zeros(1, 3)).keypoints[0].double().numpy()
        u = rng.normal(size=3)
        centre = np.array([0.0, 0.0, 0.05]) + 0.04 * u / np.linalg.norm(u)
        trans = torch.from_numpy(np.tile(centre - kp0.mean(0), (frames, 1))).float()
        out.append(PoseTrack.from_pose(hand, pose, trans, object_id="ball"))
    return out


@pytest.fixture(scope="module")
def ball() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=3, radius=0.04).apply_translation([0.0, 0.0, 0.05])


@pytest.mark.slow
def test_tracker_calibration_reaches_its_target(hand, ball):
    tracks = _grasp_like_tracks(hand, 16, 30, seed=0)
    cal = calibrate_tracker_scale(tracks, meshes=[ball] * len(tracks), target_mm=17.5, seed=0)
    assert cal.mpjpe_mm == pytest.approx(17.5, abs=0.01)
    assert abs(cal.validation_mpjpe_mm - 17.5) < 2.5
    assert 0.02 < cal.occluded_fraction < 0.8 and cal.floor_mpjpe_mm < 5.0
    assert (cal.nominal_mpjpe_mm > 17.5) == (cal.scale < 1)
    # Independent check: the calibrated model on fresh tracks through apply_noise.
    fresh = _grasp_like_tracks(hand, 16, 30, seed=1)
    model = cal.noise()
    assert model == TrackerNoise().scaled(cal.scale)
    errs = [np.linalg.norm(apply_noise(t, model, seed=100 + i, mesh=ball).keypoints - t.keypoints, axis=-1)
            for i, t in enumerate(fresh)]  # fmt: skip
    assert abs(np.mean(errs) * 1e3 - 17.5) < 2.5
    with pytest.raises(GshoiError, match="does not reach"):
        calibrate_tracker_scale(tracks[:2], target_mm=500.0, max_scale=4.0)
    with pytest.raises(GshoiError, match="one per track"):
        calibrate_tracker_scale(tracks, meshes=[ball])


@pytest.mark.slow
def test_build_noise_phase_meets_both_targets(hand, ball, tmp_path):
    """The build's noise phase on a small set (4 train + 1 test ball objects, grasp-like tracks):
    the paper and tracker calibrations, the manifest's per-split MPJPE (checked against the files)
    and the occlusion masks of the written tracker tracks."""
    from gshoi.data import build
    from gshoi.data.dataset import DatasetWriter

    w = DatasetWriter(tmp_path / "d")
    tracks = _grasp_like_tracks(hand, 15, 30, seed=2)
    for i in range(5):
        oid = f"ball-{i:04d}"
        w.add_object(oid, ball, split="train" if i < 4 else "test")
        for j in range(3):
            w.add_sequence(f"{oid}-{j}", oid, tracks[3 * i + j])
    info = build._add_noise(w, build.load_preset("small")["noise"], 0, progress=False)
    for cond, target, tol in (("paper", 23.0, 2.0), ("tracker", 17.5, 2.5)):
        c = info["conditions"][cond]
        assert c["target_mpjpe_mm"] == target and c["tolerance_mm"] == tol
        assert set(c["achieved_mpjpe_mm"]) == {"train", "test", "all"}
        assert c["within_tolerance"] and abs(c["achieved_mpjpe_mm"]["all"] - target) <= tol, (cond, c)
    tc = info["tracker_calibration"]
    assert tc["mpjpe_mm"] == pytest.approx(17.5, abs=0.01) and tc["occlusion"]
    assert tc["achieved_mpjpe_mm"] == info["conditions"]["tracker"]["achieved_mpjpe_mm"]
    assert noise_from_dict(info["tracker"]) == TrackerNoise().scaled(tc["scale"])
    errs, occluded = [], []
    for sid, e in w.sequences.items():
        gt = PoseTrack.load(w.root / "sequences" / sid / "gt.npz")
        tr = PoseTrack.load(w.root / "sequences" / sid / "tracker.npz")
        err = np.linalg.norm(tr.keypoints - gt.keypoints, axis=-1).mean() * 1e3
        assert err == pytest.approx(e["tracker_mpjpe_mm"], rel=1e-6)
        errs.append(err)
        occluded.append(tr.extras["occluded"])
        np.testing.assert_array_equal(
            tr.extras["occluded"],
            occluded_keypoints(gt.keypoints, DEFAULT_CAMERA, ball, TrackerNoise().occlusion_margin),
        )
    assert np.mean(errs) == pytest.approx(info["conditions"]["tracker"]["achieved_mpjpe_mm"]["all"], rel=1e-6)
    assert 0 < np.mean(occluded) < 1
