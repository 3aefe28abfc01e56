"""gshoi.eval.metrics: each metric against an independent expectation (analytic geometry, known errors)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from skimage.metrics import structural_similarity

from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError, ShapeError
from gshoi.eval.image_metrics import psnr, ssim
from gshoi.eval.metrics import (
    MetricConfig,
    contact_map,
    contact_scores,
    evenly_spaced,
    hand_points,
    intersection_volume,
    jitter,
    mpjpe,
    penetration_depth,
    sequence_metrics,
)
from gshoi.mesh import signed_distance

HALF = np.array([0.05, 0.04, 0.03])  # box half extents (m)


def _box(half=HALF, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=2 * np.asarray(half))
    m.apply_translation(centre)
    return m


def _box_sdf(p: np.ndarray, half=HALF) -> np.ndarray:
    q = np.abs(p) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(q.max(1), 0)
    return outside + inside


def test_signed_distance_matches_analytic_box():
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.08, 0.08, size=(500, 3))
    m = _box()
    got = signed_distance(p, m.vertices, m.faces)
    np.testing.assert_allclose(got, _box_sdf(p), atol=1e-9)
    assert (got < 0).sum() > 50  # some inside, negative


def test_penetration_depth_known_depths():
    m = _box()
    # Points on the +x face's normal line at depths 2, 6 mm inside and 3, 10 mm outside, two frames.
    x = lambda d: [HALF[0] - d, 0.001, -0.002]  # noqa: E731
    pts = np.array([[x(0.002), x(-0.003)], [x(0.006), x(-0.010)]])  # [F=2, N=2, 3]
    sdf = signed_distance(pts.reshape(-1, 3), m.vertices, m.faces).reshape(2, 2)
    pd = penetration_depth(sdf)
    assert pd["pd_mean_mm"] == pytest.approx(4.0, abs=1e-6)  # (2 + 6) / 2, pooled
    assert pd["pd_all_mm"] == pytest.approx(2.0, abs=1e-6)  # (2 + 0 + 6 + 0) / 4
    assert pd["pd_max_mm"] == pytest.approx(6.0, abs=1e-6)
    none = penetration_depth(np.full((3, 4), 0.01))
    assert none["pd_mean_mm"] == 0.0 and none["pd_all_mm"] == 0.0 and none["pd_max_mm"] == 0.0


def test_pd_is_pooled_not_mean_of_frame_means():
    # Frame 0: one point 1 mm deep; frame 1: three points 5 mm deep. Pooled: 16/4 = 4 mm
    # (a mean of per-frame means would give 3 mm).
    sdf = np.array([[-0.001, 0.01, 0.01], [-0.005, -0.005, -0.005]])
    assert penetration_depth(sdf)["pd_mean_mm"] == pytest.approx(4.0)


def test_mpjpe_known_offset():
    rng = np.random.default_rng(2)
    gt = rng.normal(size=(7, 21, 3)) * 0.05
    d = rng.normal(size=(7, 21, 3))
    d *= 0.005 / np.linalg.norm(d, axis=-1, keepdims=True)  # every joint 5 mm off, random direction
    assert mpjpe(gt + d, gt) == pytest.approx(5.0, rel=1e-9)
    with pytest.raises(ShapeError):
        mpjpe(gt[:3], gt)


def test_contact_scores_hand_made_maps():
    pred = np.array([1, 1, 0, 0, 1, 0], bool)
    gt = np.array([1, 0, 0, 1, 1, 0], bool)  # tp 2, fp 1, fn 1, tn 2
    s = contact_scores(pred, gt)
    assert s["contact_iou"] == pytest.approx(0.5)
    assert s["contact_f1"] == pytest.approx(2 / 3)
    assert s["contact_acc"] == pytest.approx(4 / 6)
    empty = contact_scores(np.zeros(5, bool), np.zeros(5, bool))
    assert empty == {"contact_iou": 1.0, "contact_f1": 1.0, "contact_acc": 1.0}
    miss = contact_scores(np.zeros(4, bool), np.array([1, 0, 0, 0], bool))
    assert miss["contact_iou"] == 0.0 and miss["contact_f1"] == 0.0 and miss["contact_acc"] == 0.75


def test_contact_map_any_frame():
    sdf = np.array([[0.010, 0.003, 0.020], [0.005, 0.010, -0.001]])  # [F=2, N=3]
    np.testing.assert_array_equal(contact_map(sdf, 0.004), [False, True, True])


def test_jitter_of_constant_acceleration():
    fps, F = 30.0, 12
    t = np.arange(F) / fps
    a = np.random.default_rng(3).normal(size=(21, 3))  # per-joint constant acceleration
    k = 0.5 * a[None] * t[:, None, None] ** 2 + 0.1 * t[:, None, None]
    assert jitter(k, fps) == pytest.approx(np.linalg.norm(a, axis=1).mean(), rel=1e-6)
    assert jitter(np.ones((5, 21, 3)), fps) == 0.0
    assert np.isnan(jitter(k[:2], fps))


def test_psnr_known_mse():
    ref = np.zeros((8, 8, 3))
    assert psnr(ref + 0.1, ref) == pytest.approx(20.0)  # MSE 0.01
    assert psnr(ref + 0.01, ref) == pytest.approx(40.0)
    assert psnr(ref, ref, cap_db=100.0) == 100.0


@pytest.mark.parametrize("shape", [(40, 50, 3), (33, 29)])
def test_ssim_matches_skimage(shape):
    rng = np.random.default_rng(4)
    a = rng.random(shape)
    b = np.clip(a + 0.15 * rng.normal(size=shape), 0, 1)
    kw = {"channel_axis": -1} if len(shape) == 3 else {}
    want = structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0, **kw
    )
    assert ssim(a, b) == pytest.approx(want, abs=1e-9)
    assert ssim(a, a) == pytest.approx(1.0)


def test_intersection_volume_of_two_boxes():
    a = _box((0.02, 0.02, 0.02), (0.0, 0.0, 0.0))
    b = _box((0.03, 0.015, 0.025), (0.025, 0.01, -0.013))
    lo = np.maximum(a.bounds[0], b.bounds[0])
    hi = np.minimum(a.bounds[1], b.bounds[1])
    want = float(np.prod(np.clip(hi - lo, 0, None)))  # 1.5 × 2.5 × 3.2 cm
    pitch = 1e-3
    got = intersection_volume(a.vertices, a.faces, b.vertices, b.faces, pitch)
    area = 2 * sum(x * y for x, y in [(hi - lo)[[0, 1]], (hi - lo)[[1, 2]], (hi - lo)[[0, 2]]])
    assert abs(got - want) <= 0.5 * area * pitch + 1e-12
    far = _box((0.01, 0.01, 0.01), (0.1, 0.0, 0.0))
    assert intersection_volume(far.vertices, far.faces, a.vertices, a.faces, pitch) == 0.0


def test_evenly_spaced():
    assert evenly_spaced(40, 1) == [39]
    assert evenly_spaced(40, 2) == [19, 39]
    assert evenly_spaced(40, 4) == [9, 19, 29, 39]
    assert evenly_spaced(3, 10) == [0, 1, 2]
    with pytest.raises(GshoiError):
        evenly_spaced(0, 2)


# -------------------------------------------------------------------------- on a hand track
@pytest.fixture(scope="module")
def hand_gaussians():
    from gshoi.eval.dataset import hand_gaussians_for

    return hand_gaussians_for("right", 500)


def _track(hg, shift=(0.0, 0.0, 0.0), F=5) -> PoseTrack:
    pose = torch.zeros(F, 16, 3)
    pose[:, 1:, 2] = torch.linspace(0.1, 0.5, F)[:, None]  # fingers bend over time
    trans = torch.tensor([0.0, 0.0, 0.085]) + torch.tensor(shift)  # hand above the box (z > 3 cm)
    return PoseTrack.from_pose(hg.hand, pose, trans.expand(F, 3).clone())


def test_hand_points_follow_translation(hand_gaussians):
    base = _track(hand_gaussians)
    shape = 0.05 * torch.randn(hand_gaussians.hand.shape_dim, generator=torch.Generator().manual_seed(0))
    tr = PoseTrack.from_pose(hand_gaussians.hand, base.pose, torch.from_numpy(base.trans), shape)
    posed = hand_gaussians.posed(tr.pose, torch.from_numpy(tr.trans), shape.expand(len(tr), -1)).means
    np.testing.assert_allclose(hand_points(tr, hand_gaussians), posed.numpy(), atol=1e-6)  # = full posing
    a = hand_points(base, hand_gaussians)
    b = hand_points(_track(hand_gaussians, (0.01, -0.02, 0.005)), hand_gaussians)
    assert a.shape == (5, 500, 3)
    np.testing.assert_allclose(b - a, np.broadcast_to([0.01, -0.02, 0.005], a.shape), atol=1e-6)


def test_sequence_metrics_identity_and_shift(hand_gaussians):
    from gshoi.gaussians.synthetic import synthetic_object_gaussians

    mesh = _box()
    g = synthetic_object_gaussians(mesh, n_surface=400, n_interior=50)
    cfg = MetricConfig(views=1, size=32, render_frames=1, iv_frames=1, iv_pitch_mm=4.0)
    gt = _track(hand_gaussians)
    same = sequence_metrics(gt, gt, mesh, g, hand_gaussians, config=cfg)
    assert same["mpjpe_mm"] == 0.0 and same["contact_iou"] == 1.0 and same["ssim"] == pytest.approx(1.0)
    assert same["psnr"] == cfg.psnr_cap_db
    # An identical track reuses the GT renders: valid because rendering is deterministic.
    from gshoi.eval.image_metrics import render_views
    from gshoi.eval.metrics import prepare_reference

    ref = prepare_reference(gt, mesh, g, hand_gaussians, cfg)
    again = render_views(gt, ref.frames, g, hand_gaussians, ref.cameras, cfg)
    assert np.array_equal(again, ref.images) and ref.images.shape == (1, 1, 32, 32, 3)
    assert 0.05 < ref.images.std()  # hand and object are in view, not a blank image
    moved = sequence_metrics(
        _track(hand_gaussians, (0.0, 0.0, 0.01)), gt, mesh, g, hand_gaussians, config=cfg
    )
    assert moved["mpjpe_mm"] == pytest.approx(10.0, abs=1e-3)
    assert moved["psnr"] < 60 and moved["ssim"] < 1.0
    # Pushing the hand 2 cm down into the box makes penetration grow.
    deep = sequence_metrics(
        _track(hand_gaussians, (0.0, 0.0, -0.02)), gt, mesh, g, hand_gaussians, config=cfg
    )
    assert same["pd_all_mm"] == 0.0 and same["iv_cm3"] == 0.0
    assert (
        deep["pd_mean_mm"] > 1.0
        and deep["pd_all_mm"] > 0
        and deep["iv_cm3"] > 0
        and deep["contact_iou"] < 1.0
    )
    assert deep["pd_max_mm"] >= deep["pd_mean_mm"] >= deep["pd_all_mm"]
    with pytest.raises(GshoiError):
        sequence_metrics(gt.frames(slice(0, 3)), gt, mesh, g, hand_gaussians, config=cfg)
