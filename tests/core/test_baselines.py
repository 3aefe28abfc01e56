"""The denoiser's honest baselines (gshoi.baselines): the low-pass, the fit alone, the CLI."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d

from gshoi.baselines import Baseline, fit_baseline, lowpass_baseline, lowpass_keypoints
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.hand import OpenHand, named_pose
from gshoi.hand.fit import Smoothness, fit_track

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def noisy() -> PoseTrack:
    """12 frames of a grasp sliding along x, keypoints with 4 mm noise, on a moving object."""
    hand = OpenHand()
    F = 12
    pose = named_pose(hand, "grasp").expand(F, 16, 3).clone()
    trans = torch.zeros(F, 3)
    trans[:, 0] = torch.linspace(0, 0.02, F)
    t = PoseTrack.from_pose(hand, pose, trans, object_id="box", object_trans=trans.flip(0), phase=[2] * F)
    rng = np.random.default_rng(0)
    t.keypoints = (t.keypoints + rng.normal(0, 0.004, t.keypoints.shape)).astype(np.float32)
    return t


def small_fit(joints, track):
    """The denoiser's pose fit (gshoi.hand.fit.fit_track), few iterations to keep the test quick."""
    return fit_track(OpenHand(), joints, track, Smoothness(10.0, 10.0, 1.0, order=2), 8)


def test_lowpass_of_a_constant_is_the_constant():
    kp = np.broadcast_to(np.random.default_rng(1).normal(size=(21, 3)), (30, 21, 3))
    for edges in ("reflect", "nearest"):
        np.testing.assert_allclose(lowpass_keypoints(kp, 3.0, edges=edges), kp, atol=1e-12)


def test_lowpass_of_a_line_is_the_line_away_from_the_ends():
    F, sigma = 60, 3.0
    t = np.arange(F, dtype=np.float64)[:, None, None]
    kp = 0.1 + 0.002 * t * np.linspace(-1, 1, 63).reshape(1, 21, 3)  # each coordinate linear in time
    out = lowpass_keypoints(kp, sigma)
    inner = slice(int(4 * sigma) + 1, F - int(4 * sigma) - 1)  # beyond the kernel's reach of the ends
    np.testing.assert_allclose(out[inner], kp[inner], atol=1e-12)
    assert np.abs(out[0] - kp[0]).max() > 1e-4  # (the mirrored ends bend it: the check can fail)


def test_lowpass_equals_the_benchmarks_old_filter():
    """bench/denoise_table.py's numbers: its former filter was scipy's, end frames held."""
    kp = np.random.default_rng(2).normal(size=(25, 21, 3)).astype(np.float32)
    old = gaussian_filter1d(np.asarray(kp, dtype=np.float64), 3.0, axis=0, mode="nearest")
    np.testing.assert_array_equal(lowpass_keypoints(kp, 3.0, edges="nearest"), old)


def test_nan_frames_are_interpolated_not_spread():
    rng = np.random.default_rng(3)
    kp = rng.normal(size=(20, 21, 3))
    holed = kp.copy()
    holed[[0, 7, 8]] = np.nan  # dropped frames, one at the start
    holed[12, 4] = np.inf  # one lost keypoint
    filled = kp.copy()
    filled[0] = kp[1]  # held before the first observation
    filled[7] = kp[6] + (kp[9] - kp[6]) / 3  # linear between the neighbours
    filled[8] = kp[6] + 2 * (kp[9] - kp[6]) / 3
    filled[12, 4] = (kp[11, 4] + kp[13, 4]) / 2
    out = lowpass_keypoints(holed, 2.0)
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out, gaussian_filter1d(filled, 2.0, axis=0, mode="reflect"), atol=1e-12)
    with pytest.raises(GshoiError, match="sigma"):
        lowpass_keypoints(kp, -1.0)


def test_sigma_zero_is_the_fit_baseline(noisy):
    fit = fit_baseline(noisy, small_fit)
    np.testing.assert_array_equal(lowpass_baseline(noisy, small_fit, 0.0).keypoints, fit.keypoints)
    near = lowpass_baseline(noisy, small_fit, 1e-3)
    np.testing.assert_allclose(near.keypoints, fit.keypoints, atol=1e-5)
    # The low-pass helps on this noise (the fit's own smoothing aside) and keeps the object motion.
    lp = lowpass_baseline(noisy, small_fit, 3.0)
    np.testing.assert_array_equal(lp.object_trans, noisy.object_trans)
    np.testing.assert_array_equal(lp.phase, noisy.phase)
    assert not np.allclose(lp.keypoints, fit.keypoints, atol=1e-4)


def test_nan_keypoints_give_a_finite_fit(noisy):
    kp = noisy.keypoints.copy()
    kp[3:5] = np.nan
    holed = PoseTrack(
        noisy.global_orient, noisy.finger_pose, noisy.trans, noisy.shape, kp, object_id=noisy.object_id
    )
    out = Baseline("lowpass", small_fit)(holed).track
    assert np.isfinite(out.keypoints).all() and len(out) == len(noisy)
    with pytest.raises(GshoiError, match="'lowpass' or 'fit'"):
        Baseline("median", small_fit)


def test_cli_round_trip(noisy, tmp_path):
    """``gshoi denoise --method lowpass`` writes a loadable track: the baseline with the shipped
    denoiser's pose fit (no --object needed)."""
    from gshoi.cli import main
    from gshoi.denoiser import Denoiser

    inp = noisy.save(tmp_path / "in.npz")
    assert (
        main(
            [
                "denoise",
                "--method",
                "lowpass",
                "--sigma",
                "2",
                "--input",
                str(inp),
                "--output",
                str(tmp_path / "o"),
            ]
        )
        == 0
    )
    out = PoseTrack.load(tmp_path / "o.npz")
    expect = lowpass_baseline(PoseTrack.load(inp), Denoiser().fit, 2.0)
    np.testing.assert_allclose(out.keypoints, expect.keypoints, atol=1e-6)
    np.testing.assert_array_equal(out.object_trans, noisy.object_trans)
    assert main(["denoise", "--method", "fit", "--sigma", "2", "--input", str(inp), "--output", "x.npz"]) == 2


def test_cli_dataset_split(noisy, tmp_path):
    """``gshoi denoise --method fit --data DIR`` writes ``sequences/<id>/<name>.npz``: the fit baseline."""
    from gshoi.cli import main
    from gshoi.data.dataset import Dataset, DatasetWriter
    from gshoi.data.shapes import make_shape
    from gshoi.denoiser import Denoiser
    from gshoi.gaussians.synthetic import synthetic_object_gaussians

    mesh = make_shape("box")
    w = DatasetWriter(tmp_path / "d")
    w.add_object(
        "box-0000", mesh, synthetic_object_gaussians(mesh, n_surface=200, n_interior=10, seed=0), split="test"
    )
    w.add_sequence("box-0000_g00", "box-0000", noisy, noisy)
    w.write_manifest()
    assert main(["denoise", "--method", "fit", "--data", str(tmp_path / "d"), "--name", "fitonly"]) == 0
    got = Dataset.open(tmp_path / "d").load_track("box-0000_g00", "fitonly")
    np.testing.assert_allclose(got.keypoints, fit_baseline(noisy, Denoiser().fit).keypoints, atol=1e-6)


def test_the_denoiser_keeps_the_object_motion_too(noisy):
    """The denoiser rebuilds the hand (fit, GDP) in the object frame; the input's object pose and
    phases (format 2) stay on its outputs, as on the baselines'."""
    from gshoi.data.shapes import make_shape
    from gshoi.denoiser import DenoiseConfig, Denoiser
    from gshoi.gaussians.synthetic import synthetic_object_gaussians

    g = synthetic_object_gaussians(make_shape("box"), n_surface=300, n_interior=10, seed=0)
    res = Denoiser(config=DenoiseConfig(gdp="fast", fit_iterations=3))(noisy, g)
    for out in (res.track, res.diffused):
        np.testing.assert_array_equal(out.object_trans, noisy.object_trans)
        np.testing.assert_array_equal(out.object_rot, noisy.object_rot)
        np.testing.assert_array_equal(out.phase, noisy.phase)
    with pytest.raises(GshoiError, match="object motion of a 12-frame track"):
        noisy.frames(slice(0, 3)).with_object_motion(noisy)


def test_world_frame_lowpass_blurs_a_carried_hand_the_object_frame_does_not():
    """A hand still in the object frame while the object accelerates: smoothing in the object
    frame returns it unchanged (a constant), smoothing the world keypoints does not; for a still
    object the two frames give the same keypoints."""
    hand = OpenHand()
    F = 30
    pose = named_pose(hand, "grasp").expand(F, 16, 3).clone()
    u = np.linspace(0, 1, F)
    lift = np.zeros((F, 3))
    lift[:, 2] = 0.12 * u**3 * (10 - 15 * u + 6 * u * u)  # min-jerk 12 cm
    rot = np.zeros((F, 3))
    rot[:, 0] = 0.5 * u**2
    carried = PoseTrack.from_pose(hand, pose, torch.zeros(F, 3), object_rot=rot, object_trans=lift)
    kp = carried.keypoints.astype(np.float64)
    np.testing.assert_allclose(carried.to_object(carried.world_keypoints()), kp, atol=1e-6)
    obj = lowpass_keypoints(kp, 3.0)
    world = carried.to_object(lowpass_keypoints(carried.world_keypoints(), 3.0))
    np.testing.assert_allclose(obj, kp, atol=1e-6)
    assert np.linalg.norm(world - kp, axis=-1).max() > 1e-3  # > 1 mm of blur somewhere
    still = PoseTrack.from_pose(hand, pose, torch.zeros(F, 3))
    a = lowpass_baseline(still, small_fit, 3.0, frame="object")
    b = lowpass_baseline(still, small_fit, 3.0, frame="world")
    np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-5)
    with pytest.raises(GshoiError, match="frame"):
        lowpass_baseline(still, small_fit, 3.0, frame="camera")
