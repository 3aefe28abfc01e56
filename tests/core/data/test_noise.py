"""Noise models: PCA basis, the paper's protocol and its calibration, the tracker-like model."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from gshoi import geometry as geo
from gshoi.data.noise import (
    PaperNoise,
    PosePCA,
    TrackerNoise,
    apply_noise,
    ar1,
    calibrate_pose_std,
    drop_mask,
    noise_from_dict,
    sample_grasp_like_poses,
)
from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, GshoiError
from gshoi.hand import OpenHand, named_pose
from gshoi.hand.topology import FINGER_JOINTS, FINGERS, KEYPOINT_PARENTS

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def poses() -> torch.Tensor:
    return sample_grasp_like_poses(3000, seed=0)


@pytest.fixture(scope="module")
def pca(poses) -> PosePCA:
    return PosePCA.fit(poses[:, 1:])


def _track(hand, pose: torch.Tensor, fps: float = 30.0, side: str = "right") -> PoseTrack:
    return PoseTrack.from_pose(
        hand, pose, torch.full((len(pose), 3), 0.1), object_id="obj", fps=fps, side=side
    )


def _constant_track(hand, n: int, name: str = "grasp") -> PoseTrack:
    return _track(hand, named_pose(hand, name, torch.tensor([0.3, -0.2, 0.5])).expand(n, 16, 3).clone())


# -- PCA --------------------------------------------------------------------------------------------
def test_pca_matches_covariance_eigendecomposition(poses, pca):
    X = poses[:, 1:].reshape(-1, 45).double().numpy()
    C = pca.components
    np.testing.assert_allclose(C @ C.T, np.eye(24), atol=1e-10)
    assert np.all(np.diff(pca.explained_variance) <= 0) and np.all(pca.explained_variance >= 0)
    evals, evecs = np.linalg.eigh(np.cov(X.T))  # independent route: the covariance's spectrum
    np.testing.assert_allclose(pca.explained_variance, evals[::-1][:24], rtol=1e-8, atol=1e-14)
    assert pca.total_variance == pytest.approx(np.trace(np.cov(X.T)), rel=1e-10)
    for k in range(5):  # same directions up to sign (leading, well-separated components)
        assert abs(C[k] @ evecs[:, ::-1][:, k]) == pytest.approx(1.0, abs=1e-6)
    assert 0 < pca.explained_variance_ratio.sum() <= 1


def test_pca_project_reconstruct_round_trip(poses, pca):
    X = poses[:, 1:].double().numpy()
    full = PosePCA.fit(X, n_components=45)
    np.testing.assert_allclose(full.reconstruct(full.project(X)), X, atol=1e-10)
    np.testing.assert_allclose(full.reconstruct(full.project(X, whiten=True), whiten=True), X, atol=1e-10)
    # 24 components: the residual variance is exactly what the discarded components hold.
    res = X.reshape(-1, 45) - pca.reconstruct(pca.project(X)).reshape(-1, 45)
    discarded = full.explained_variance[24:].sum()
    assert (res**2).sum(1).mean() * len(X) / (len(X) - 1) == pytest.approx(discarded, rel=1e-6)
    w = pca.project(X, whiten=True)
    np.testing.assert_allclose(w.std(0, ddof=1), 1.0, rtol=1e-8)
    np.testing.assert_allclose(w.mean(0), 0.0, atol=1e-9)


def test_pca_save_load_and_errors(pca, tmp_path):
    back = PosePCA.load(pca.save(tmp_path / "pca.npz"))
    for k in ("mean", "components", "explained_variance"):
        np.testing.assert_array_equal(getattr(back, k), getattr(pca, k))
    assert back.digest() == pca.digest() and back.n_samples == pca.n_samples
    np.savez(tmp_path / "bad.npz", mean=np.zeros(45))
    with pytest.raises(FileFormatError, match="lacks"):
        PosePCA.load(tmp_path / "bad.npz")
    (tmp_path / "junk.npz").write_bytes(b"nope")
    with pytest.raises(FileFormatError):
        PosePCA.load(tmp_path / "junk.npz")
    with pytest.raises(GshoiError, match="more than 24"):
        PosePCA.fit(np.zeros((10, 45)))
    with pytest.raises(GshoiError):
        PosePCA.fit(np.zeros((100, 44)))


@pytest.mark.parametrize("unit", ["raw", "whitened"])
def test_pca_noise_covariance(pca, unit):
    noise = PaperNoise(pose_std=0.4, pose_unit=unit, pca=pca)
    d = noise.sample_pose_delta(40_000, np.random.default_rng(1))
    scale = np.sqrt(pca.explained_variance) if unit == "whitened" else np.ones(24)
    expect = 0.4**2 * pca.components.T @ np.diag(scale**2) @ pca.components  # analytic Σ = s² Cᵀ Λ C
    np.testing.assert_allclose(pca.noise_covariance(0.4, unit), expect, atol=1e-15)
    emp = np.cov(d.T)
    assert np.linalg.norm(emp - expect) / np.linalg.norm(expect) < 0.05
    coef = d @ pca.components.T / scale  # back in coefficient units: N(0, 0.4²) each
    np.testing.assert_allclose(coef.std(0), 0.4, rtol=0.03)
    assert np.abs(d - (coef * scale) @ pca.components).max() < 1e-12  # nothing outside the basis


# -- paper protocol ---------------------------------------------------------------------------------
def test_paper_noise_hits_its_stds(hand, pca):
    gt = _track(hand, sample_grasp_like_poses(3000, seed=5))
    noisy = apply_noise(gt, PaperNoise(pca=pca), seed=11)
    dt = noisy.trans - gt.trans
    np.testing.assert_allclose(dt.std(0), 0.01, rtol=0.05)
    np.testing.assert_allclose(dt.mean(0), 0.0, atol=3 * 0.01 / math.sqrt(3000))
    R0 = geo.axis_angle_to_matrix(torch.from_numpy(gt.global_orient).double())
    R1 = geo.axis_angle_to_matrix(torch.from_numpy(noisy.global_orient).double())
    delta = geo.matrix_to_axis_angle(R1 @ R0.transpose(-1, -2)).numpy()  # the world-frame perturbation
    np.testing.assert_allclose(delta.std(0), 0.05, rtol=0.05)
    coef = (noisy.finger_pose - gt.finger_pose).reshape(-1, 45).astype(np.float64) @ pca.components.T
    np.testing.assert_allclose(coef.std(0), 0.4, rtol=0.06)
    # Keypoints are the hand's FK of the noisy pose.
    kp = hand(noisy.pose, torch.from_numpy(noisy.trans), torch.from_numpy(noisy.shape)).keypoints
    np.testing.assert_allclose(kp.numpy(), noisy.keypoints, atol=1e-6)
    assert noisy.object_id == "obj" and noisy.fps == gt.fps


def test_left_hand_pose_noise_is_the_mirrored_basis(pca):
    left = OpenHand(side="left")
    gt = _track(left, named_pose(left, "grasp").expand(500, 16, 3).clone(), side="left")
    noisy = apply_noise(gt, PaperNoise(trans_std=0, rot_std=0, pca=pca), seed=2, hand=left)
    d = (noisy.finger_pose - gt.finger_pose).astype(np.float64) * np.array([-1.0, -1.0, 1.0])
    d = d.reshape(-1, 45)
    coef = d @ pca.components.T
    assert np.abs(d - coef @ pca.components).max() < 1e-5  # lies in the (mirrored) 24-D subspace
    np.testing.assert_array_equal(noisy.trans, gt.trans)


def test_calibration_lands_on_23mm(hand, poses, pca):
    cal = calibrate_pose_std(poses, pca, n_frames=1000, seed=0)
    assert cal.mpjpe_mm == pytest.approx(23.0, abs=0.01)
    assert abs(cal.validation_mpjpe_mm - 23.0) < 1.0
    # Translation alone: E|N(0, σ²I₃)| = 2σ√(2/π) at every keypoint.
    assert cal.trans_only_mm == pytest.approx(1e3 * 0.01 * 2 * math.sqrt(2 / math.pi), rel=0.05)
    assert 0 < cal.rot_only_mm < cal.trans_only_mm and 0 < cal.pose_only_mm
    assert cal.pose_std > 0 and (cal.nominal_mpjpe_mm > 23.0) == (cal.pose_std < 0.4)  # monotone in the std
    share = np.asarray(cal.component_share)
    assert share.shape == (24,) and np.all(share >= 0) and share.sum() == pytest.approx(1.0)
    json.dumps(cal.to_dict())
    # Independent check: the calibrated noise on fresh poses through apply_noise.
    test = _track(hand, sample_grasp_like_poses(1000, seed=9))
    noisy = apply_noise(test, cal.noise(pca), seed=4)
    mpjpe = np.linalg.norm(noisy.keypoints - test.keypoints, axis=-1).mean() * 1e3
    assert 21.0 <= mpjpe <= 25.0
    with pytest.raises(GshoiError, match="alone give"):
        calibrate_pose_std(poses, pca, trans_std=0.05, n_frames=200)


# -- tracker model ----------------------------------------------------------------------------------
_QUIET = dict(
    trans_jitter_std=0.0, rot_jitter_std=0.0, finger_jitter_std=0.0, bias_std=0.0, scale_std=0.0,
    bone_length_std=0.0, keypoint_std=0.0, drop_rate=0.0,
)  # fmt: skip


def _lag1(x: np.ndarray) -> float:
    x = x - x.mean(0)
    return float((x[1:] * x[:-1]).sum() / (x * x).sum())


def test_ar1_statistics():
    rho = math.exp(-1 / 3)
    x = ar1(np.random.default_rng(0), 20_000, (4,), 0.5, rho)
    assert x.std() == pytest.approx(0.5, rel=0.05)
    assert _lag1(x) == pytest.approx(rho, abs=0.02)
    assert _lag1(ar1(np.random.default_rng(1), 20_000, (2,), 1.0, 0.0)) == pytest.approx(0.0, abs=0.02)


def test_tracker_jitter_is_correlated_in_time(hand):
    gt = _constant_track(hand, 3000)
    model = TrackerNoise(**{**_QUIET, "trans_jitter_std": 0.004, "finger_jitter_std": 0.05}, jitter_tau=0.1)
    noisy = apply_noise(gt, model, seed=3)
    rho = math.exp(-1 / (30 * 0.1))
    assert model.rho(30.0) == pytest.approx(rho)
    dt = noisy.trans - gt.trans
    assert dt.std() == pytest.approx(0.004, rel=0.1)
    assert _lag1(dt) == pytest.approx(rho, abs=0.05)
    e0 = hand.pose_to_euler(gt.pose.double())
    e1 = hand.pose_to_euler(noisy.pose.double())
    flex = (e1 - e0)[..., 2].numpy()
    assert _lag1(flex) == pytest.approx(rho, abs=0.05)
    assert flex.std() == pytest.approx(0.05, rel=0.1)
    off = (e1 - e0)[..., :2].numpy()
    assert off.std() == pytest.approx(0.3 * 0.05, rel=0.15)


def test_per_finger_flexion_bias(hand):
    gt = _constant_track(hand, 20)
    model = TrackerNoise(**{**_QUIET, "bias_std": 0.08}, bias_mean=-0.05)
    e0 = hand.pose_to_euler(gt.pose.double())
    biases = []
    for seed in range(150):
        noisy = apply_noise(gt, model, seed=seed)
        b = noisy.extras["finger_bias"].astype(np.float64)
        d = (hand.pose_to_euler(noisy.pose.double()) - e0).numpy()
        for f, finger in enumerate(FINGERS):
            j = np.asarray(FINGER_JOINTS[finger]) - 1
            np.testing.assert_allclose(d[:, j, 2], b[f], atol=2e-5)  # constant, on flexion
        assert np.abs(d[..., :2]).max() < 2e-5  # twist and abduction untouched
        biases.append(b)
    biases = np.concatenate(biases)  # 750 draws
    assert biases.mean() == pytest.approx(-0.05, abs=3 * 0.08 / math.sqrt(len(biases)))
    assert biases.std() == pytest.approx(0.08, rel=0.1)


def test_finger_length_mismatch_shows_in_bone_lengths(hand):
    gt = _constant_track(hand, 3)
    model = TrackerNoise(**{**_QUIET, "scale_std": 0.03, "bone_length_std": 0.05})
    par = np.asarray(KEYPOINT_PARENTS[1:])

    def bones(kp):
        return np.linalg.norm(kp[:, 1:] - kp[:, par], axis=-1)  # [F, 20]

    ref = bones(gt.keypoints)
    logs = []
    for seed in range(120):
        noisy = apply_noise(gt, model, seed=seed)
        L = bones(noisy.keypoints)
        np.testing.assert_allclose(L, L[:1].repeat(len(L), 0), rtol=1e-5)  # constant within a track
        logs.append(np.log(L[0] / ref[0]))
    logs = np.stack(logs)  # [tracks, 20]
    assert logs.std() == pytest.approx(math.hypot(0.03, 0.05), rel=0.1)
    # The global scale is shared by all bones of a track: their log ratios correlate by s²/(s² + b²).
    c = np.corrcoef(logs[:, 0], logs[:, 10])[0, 1]
    assert c == pytest.approx(0.03**2 / (0.03**2 + 0.05**2), abs=0.2)


def test_dropped_frames_rate_bursts_and_hold(hand):
    m = drop_mask(np.random.default_rng(0), 200_000, 0.05, 4.0)
    assert m.mean() == pytest.approx(0.05, rel=0.1)
    starts = np.flatnonzero(np.diff(m.astype(int)) == 1)
    assert m.sum() / len(starts) == pytest.approx(4.0, rel=0.1)  # mean run length
    gt = _track(hand, sample_grasp_like_poses(2000, seed=3))
    model = TrackerNoise(**{**_QUIET, "drop_rate": 0.1, "keypoint_std": 0.002}, drop_burst=3.0)
    noisy = apply_noise(gt, model, seed=1)
    dropped = noisy.extras["dropped"]
    assert not dropped[0] and dropped.mean() == pytest.approx(0.1, abs=0.03)
    idx = np.flatnonzero(dropped)
    np.testing.assert_array_equal(noisy.finger_pose[idx], noisy.finger_pose[idx - 1])
    np.testing.assert_array_equal(noisy.trans[idx], noisy.trans[idx - 1])
    ok = ~dropped
    np.testing.assert_allclose(noisy.finger_pose[ok], gt.finger_pose[ok], atol=1e-6)
    obs = noisy.extras["observed_keypoints"]
    np.testing.assert_array_equal(obs[idx], obs[idx - 1])  # held, noise included
    assert (obs[ok] - noisy.keypoints[ok]).std() == pytest.approx(0.002, rel=0.05)
    nan = apply_noise(gt, TrackerNoise(**{**_QUIET, "drop_rate": 0.1}, drop_mode="nan"), seed=1)
    np.testing.assert_array_equal(np.isnan(nan.extras["observed_keypoints"]).all((1, 2)), dropped)
    assert np.isfinite(nan.keypoints).all()


def test_seeds_reproduce_and_models_serialise(hand, pca, tmp_path):
    gt = _track(hand, sample_grasp_like_poses(60, seed=1))
    models = [PaperNoise(pose_std=0.25, pca=pca), TrackerNoise()]
    a, b = apply_noise(gt, models, seed=7), apply_noise(gt, models, seed=7)
    for k in ("global_orient", "finger_pose", "trans", "shape", "keypoints"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    np.testing.assert_array_equal(a.extras["observed_keypoints"], b.extras["observed_keypoints"])
    c = apply_noise(gt, models, seed=8)
    assert not np.allclose(a.keypoints, c.keypoints)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    np.testing.assert_array_equal(apply_noise(gt, models, g1).trans, apply_noise(gt, models, g2).trans)
    back = PoseTrack.load(a.save(tmp_path / "noisy.npz"))
    np.testing.assert_array_equal(back.extras["dropped"], a.extras["dropped"])
    for m in models:
        d = json.loads(json.dumps(m.to_dict()))
        again = noise_from_dict(d, pca=pca)
        assert again == m and again.to_dict() == m.to_dict()
    other = PosePCA.fit(sample_grasp_like_poses(200, seed=99)[:, 1:])
    with pytest.raises(GshoiError, match="digest"):
        noise_from_dict(models[0].to_dict(), pca=other)
    with pytest.raises(GshoiError, match="unknown fields"):
        noise_from_dict({"kind": "tracker", "wobble": 1.0})
    with pytest.raises(GshoiError, match="kind"):
        noise_from_dict({"kind": "gaussian"})


def test_validation_errors(hand):
    gt = _constant_track(hand, 4)
    with pytest.raises(GshoiError, match="PosePCA"):
        apply_noise(gt, PaperNoise(), seed=0)
    with pytest.raises(GshoiError):
        TrackerNoise(bias_std=-1.0)
    with pytest.raises(GshoiError, match="drop_mode"):
        TrackerNoise(drop_mode="zero")
    with pytest.raises(GshoiError, match="drop_burst"):
        TrackerNoise(drop_rate=0.8, drop_burst=2.0)
    with pytest.raises(GshoiError, match="unit"):
        PaperNoise(pose_unit="degrees")
    short = PoseTrack(gt.global_orient, gt.finger_pose, gt.trans, np.zeros(10), gt.keypoints)
    with pytest.raises(GshoiError, match="OpenHand shape"):
        apply_noise(short, TrackerNoise(), seed=0, hand=hand)
    mano_like = PoseTrack(
        gt.global_orient, gt.finger_pose, gt.trans, np.zeros(10), gt.keypoints, hand_model="mano"
    )
    with pytest.raises(GshoiError, match="hand="):
        apply_noise(mano_like, TrackerNoise(), seed=0)


def test_calibration_with_per_frame_shapes_beyond_200_frames():
    """Regression: the per-component shares used all N shapes with only 200 poses."""
    from gshoi.data.noise import PosePCA, calibrate_pose_std, sample_grasp_like_poses

    poses = sample_grasp_like_poses(260, seed=3)
    pca = PosePCA.fit(poses[:, 1:])
    shape = torch.zeros(260, 21)
    cal = calibrate_pose_std(poses, pca, shape=shape, n_frames=260, target_mm=23.0)
    assert abs(cal.mpjpe_mm - 23.0) < 0.05 and len(cal.component_share) == pca.n_components
