"""StreamingIK: the compiled kinematics and Jacobian against OpenHand, round trips, tracking
accuracy against fit_pose, missing data and re-initialisation. No timing assertions (see
bench/stream_ik.py for speed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import random_euler

from gshoi import geometry as geo
from gshoi.data.noise import TrackerNoise, apply_noise
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError, ShapeError
from gshoi.hand import OpenHand, fit_pose
from gshoi.hand.stream_ik import IKResult, StreamingIK, hand_constants

pytestmark = pytest.mark.usefixtures("one_torch_thread")
K = pytest.importorskip("gshoi.hand._stream_ik_numba")
SIDES = ("right", "left")


@pytest.fixture(scope="module")
def hands64():
    return {s: OpenHand(side=s, dtype=torch.float64) for s in SIDES}


@pytest.fixture(scope="module")
def hands():
    return {s: OpenHand(side=s) for s in SIDES}


def random_pose(hand, n, g, dtype=torch.float64):
    euler = random_euler(hand, n, g, dtype)
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=dtype), dim=-1)
    go = axis * torch.rand(n, 1, generator=g, dtype=dtype) * math.pi
    return euler, go


def kernel_fk(c, R, trans, euler):
    """The kernel's forward kinematics: (keypoints [21, 3], Q, M, t)."""
    Q, M = np.empty((16, 3, 3)), np.empty((16, 3, 3))
    t, m21, kp = np.empty((16, 3)), np.empty((21, 3)), np.empty((21, 3))
    K.forward(R, trans, euler, *c.kernel_args()[:8], Q, M, t, m21, kp)
    return kp, Q, M, t


def dense_jacobian(c, R, trans, euler) -> np.ndarray:
    """[63, 51] Jacobian from the kernel's compact [21, 3, 15] one."""
    kp, Q, M, t = kernel_fk(c, R, trans, euler)
    axes, J = np.zeros((16, 3, 3)), np.empty((21, 3, 15))
    K.joint_axes(M, Q, euler, axes)
    K.keypoint_jacobian(kp, t, axes, c.chain, J)
    D = np.zeros((63, 51))
    for i in range(21):
        D[3 * i : 3 * i + 3, :6] = J[i, :, :6]
        for s, k in enumerate(c.chain[i]):
            if k > 0:
                D[3 * i : 3 * i + 3, 6 + 3 * (k - 1) : 9 + 3 * (k - 1)] = J[i, :, 6 + 3 * s : 9 + 3 * s]
    return D


@pytest.mark.parametrize("side", SIDES)
def test_kernel_forward_matches_openhand(hands64, side):
    hand = hands64[side]
    g = torch.Generator().manual_seed(0)
    shape = 0.06 * torch.randn(21, generator=g, dtype=torch.float64)
    euler, go = random_pose(hand, 8, g)
    trans = 0.1 * torch.randn(8, 3, generator=g, dtype=torch.float64)
    ref = hand(hand.euler_to_pose(euler, go), trans, shape).keypoints.numpy()
    c = hand_constants(hand, shape)
    R = geo.axis_angle_to_matrix(go).numpy()
    for i in range(8):
        kp = kernel_fk(c, R[i], trans[i].numpy(), euler[i].numpy())[0]
        np.testing.assert_allclose(kp, ref[i], atol=1e-12, rtol=0)


@pytest.mark.parametrize("side", SIDES)
def test_analytic_jacobian_matches_autodiff(hands64, side):
    """Columns: world-frame rotation about the wrist (R ← exp(δ) R), translation, Euler angles."""
    hand = hands64[side]
    g = torch.Generator().manual_seed(1)
    shape = 0.05 * torch.randn(21, generator=g, dtype=torch.float64)
    c = hand_constants(hand, shape)
    euler, go = random_pose(hand, 3, g)
    for i in range(3):
        R0 = geo.axis_angle_to_matrix(go[i])
        trans = 0.1 * torch.randn(3, generator=g, dtype=torch.float64)

        def f(x, R0=R0, e0=euler[i], t0=trans):
            orient = geo.matrix_to_axis_angle(geo.axis_angle_to_matrix(x[:3]) @ R0)
            pose = hand.euler_to_pose(e0 + x[6:].reshape(15, 3), orient)
            return hand(pose, t0 + x[3:6], shape).keypoints.reshape(-1)

        auto = torch.func.jacfwd(f)(torch.zeros(51, dtype=torch.float64)).numpy()
        ours = dense_jacobian(c, R0.numpy(), trans.numpy(), euler[i].numpy())
        np.testing.assert_allclose(ours, auto, atol=1e-10, rtol=0)
        # and against central finite differences of the kernel's own FK
        eps, x0 = 1e-6, euler[i].numpy().copy()
        for col in (6, 14, 40, 50):
            e_p, e_m = x0.copy(), x0.copy()
            e_p.reshape(-1)[col - 6] += eps
            e_m.reshape(-1)[col - 6] -= eps
            fd = (
                kernel_fk(c, R0.numpy(), trans.numpy(), e_p)[0]
                - kernel_fk(c, R0.numpy(), trans.numpy(), e_m)[0]
            )
            np.testing.assert_allclose(ours[:, col], fd.reshape(-1) / (2 * eps), atol=1e-7)


def test_arrow_solve_matches_dense_solve():
    rng = np.random.default_rng(2)
    mask = np.zeros((51, 51), dtype=bool)  # the arrow: global rows/columns, finger blocks
    mask[:6] = mask[:, :6] = True
    for f in range(5):
        mask[6 + 9 * f : 15 + 9 * f, 6 + 9 * f : 15 + 9 * f] = True
    X = rng.standard_normal((51, 51))
    H = np.where(mask, X + X.T, 0.0)
    H += np.eye(51) * (np.abs(np.linalg.eigvalsh(H)).max() + 1.0)
    g = rng.standard_normal(51)
    x = np.empty(51)
    scratch = np.empty((9, 9)), np.empty((5, 9, 7)), np.empty((6, 6)), np.empty(6)
    Hu = np.triu(H) + np.tril(rng.standard_normal((51, 51)), -1)  # only the upper triangle is read
    assert K._arrow_solve(Hu, g, x, *scratch)
    np.testing.assert_allclose(x, np.linalg.solve(H, g), atol=1e-10)
    assert not K._arrow_solve(np.triu(-H), g, x, *scratch)


@pytest.mark.parametrize("side", SIDES)
def test_round_trip_random_in_limit_poses(hands, side):
    """FK → IK → FK from a cold start (Kabsch on the palm, flat fingers), as fit_pose's test."""
    hand = hands[side]
    g = torch.Generator().manual_seed(3)
    n = 40
    euler, go = random_pose(hand, n, g, torch.float32)
    trans = 0.2 * torch.randn(n, 3, generator=g)
    shape = 0.05 * torch.randn(21, generator=g)
    target = hand(hand.euler_to_pose(euler, go), trans, shape).keypoints.double().numpy()
    ik = StreamingIK(hand, shape)
    err, refit = [], []
    for i in range(n):
        ik.reset()
        r = ik.step(target[i])
        assert r.status == "reinit"
        err.append(r.error_m)
        with torch.no_grad():
            kp = hand(torch.as_tensor(r.pose).float(), torch.as_tensor(r.trans).float(), shape).keypoints[0]
        refit.append(np.linalg.norm(kp.double().numpy() - target[i], axis=-1).mean())
    err = np.array(err)
    assert err.mean() < 1e-3 and err.max() < 5e-3
    # The reported pose reproduces the reported error through OpenHand.forward itself.
    np.testing.assert_allclose(refit, err, atol=2e-6)
    fit = fit_pose(hand, torch.as_tensor(target, dtype=torch.float32).unsqueeze(1), shape=shape)
    assert err.mean() <= float(fit.keypoint_error.mean()) + 1e-3


def smooth_motion(hand, frames: int, fps: float, seed: int) -> PoseTrack:
    """Random in-limit finger keyframes every 0.5 s blended by smoothstep; wandering wrist."""
    rng = np.random.default_rng(seed)
    lim = hand.limits.double().numpy()
    keys = lim[..., 0] + (lim[..., 1] - lim[..., 0]) * rng.random((int(frames / fps / 0.5) + 2, 15, 3))
    s = np.arange(frames) / fps / 0.5
    i = np.floor(s).astype(int)
    u = (s - i)[:, None, None]
    euler = keys[i] + (keys[i + 1] - keys[i]) * u * u * (3 - 2 * u)
    t = np.arange(frames)[:, None] / fps
    go = np.array([0.3, -1.2, 0.4]) + 0.5 * np.sin(2 * np.pi * 0.3 * t + np.array([0.0, 1.0, 2.0]))
    trans = np.array([0.0, 0.2, 0.1]) + 0.05 * np.sin(2 * np.pi * 0.2 * t + np.array([2.0, 0.5, 1.0]))
    pose = hand.euler_to_pose(torch.from_numpy(euler).float(), torch.from_numpy(go).float())
    return PoseTrack.from_pose(hand, pose, torch.from_numpy(trans).float(), fps=fps, side=hand.side)


@pytest.mark.parametrize("side", SIDES)
def test_tracking_stays_within_1mm_of_fit_pose(hands, side):
    hand = hands[side]
    track = smooth_motion(hand, 48, 120.0, seed=5)
    noisy = apply_noise(track, TrackerNoise(), 6)
    y = noisy.extras["observed_keypoints"].astype(np.float64)
    ik = StreamingIK(hand)
    res = [ik.step(y[f]) for f in range(len(y))]
    assert res[0].status == "reinit" and all(r.solved for r in res)
    ours = np.array([r.error_m for r in res])
    # fit_pose on every frame with its full iteration budget and no smoothness: the per-frame
    # optimum of the same data, limit and prior terms.
    fit = fit_pose(hand, torch.as_tensor(y, dtype=torch.float32))
    theirs = fit.keypoint_error.double().numpy()
    assert ours.mean() <= theirs.mean() + 1e-3
    assert ours[1:].max() <= theirs.max() + 3e-3
    truth = track.keypoints.astype(np.float64)
    to_truth = np.linalg.norm(np.stack([r.keypoints for r in res]) - truth, axis=-1).mean()
    with torch.no_grad():
        fit_kp = hand(fit.pose, fit.trans).keypoints.double().numpy()
    assert to_truth <= np.linalg.norm(fit_kp - truth, axis=-1).mean() + 1e-3


def test_a_clone_tracks_on_its_own(hands):
    hand = hands["right"]
    y = smooth_motion(hand, 12, 120.0, seed=2).keypoints.astype(np.float64)
    ik = StreamingIK(hand, iterations=3)
    fresh = StreamingIK(hand, iterations=3)
    alone = [fresh.step(f).keypoints for f in y[6:]]
    for f in y[:6]:
        ik.step(f)
    twin = ik.clone()  # same settings, empty track
    assert twin.iterations == 3 and not twin.tracking and ik.tracking
    cloned = [twin.step(f).keypoints for f in y[6:]]
    np.testing.assert_array_equal(np.stack(cloned), np.stack(alone))  # as a fresh solver
    assert ik.step(y[6]).status == "tracked"  # the original kept its own warm start


def test_result_fields_and_pose_format(hand):
    g = torch.Generator().manual_seed(7)
    euler, go = random_pose(hand, 1, g, torch.float32)
    pose = hand.euler_to_pose(euler, go)
    y = hand(pose).keypoints[0].double().numpy()
    r = StreamingIK(hand).step(torch.as_tensor(y))  # tensors are accepted too
    assert isinstance(r, IKResult)
    assert r.pose.shape == (16, 3) and r.trans.shape == (3,) and r.euler.shape == (15, 3)
    assert r.keypoints.shape == (21, 3) and r.iterations >= 1 and r.error_m < 1e-3
    # pose and euler agree through OpenHand's own conversions
    back = hand.euler_to_pose(torch.as_tensor(r.euler), torch.as_tensor(r.pose[0])).double().numpy()
    rot = lambda aa: geo.axis_angle_to_matrix(torch.as_tensor(aa)).numpy()  # noqa: E731
    np.testing.assert_allclose(rot(back), rot(r.pose), atol=1e-6)


def test_missing_and_low_confidence_keypoints(hand):
    g = torch.Generator().manual_seed(8)
    euler, go = random_pose(hand, 1, g, torch.float32)
    truth = hand(hand.euler_to_pose(euler, go)).keypoints[0].double().numpy()
    y = truth.copy()
    y[8] = np.nan  # index tip lost
    y[4, 0] = np.inf  # thumb tip non-finite
    y[12] += 0.05  # middle tip wildly wrong, confidence 0
    conf = np.ones(21)
    conf[12] = 0.0
    conf[16] = np.nan  # a non-finite confidence counts as 0
    y[16] += 0.05
    ik = StreamingIK(hand)
    r = ik.step(y, conf)
    seen = [i for i in range(21) if i not in (4, 8, 12, 16)]
    assert r.solved and np.isfinite(r.pose).all()
    assert np.linalg.norm(r.keypoints[seen] - truth[seen], axis=-1).mean() < 1e-3
    with pytest.raises(ShapeError):
        ik.step(y, np.ones(20))
    with pytest.raises(ShapeError):
        ik.step(y[:20])


def test_unsolvable_frames_hold_the_last_solution_then_reinit(hand):
    g = torch.Generator().manual_seed(9)
    euler, go = random_pose(hand, 1, g, torch.float32)
    y = hand(hand.euler_to_pose(euler, go), torch.tensor([0.1, 0.0, 0.3])).keypoints[0].double().numpy()
    ik = StreamingIK(hand, lost_after=3)
    first = ik.step(np.full((21, 3), np.nan))
    assert first.status == "lost" and np.isfinite(first.pose).all() and math.isnan(first.error_m)
    ok = ik.step(y)
    assert ok.status == "reinit" and ik.tracking
    blind = y.copy()
    blind[2:] = np.nan  # two keypoints left: too few to solve
    for n in range(3):
        held = ik.step(blind)
        assert held.status == "held" and held.iterations == 0 and math.isnan(held.error_m)
        np.testing.assert_array_equal(held.pose, ok.pose)
        assert ik.tracking == (n < 2)
    again = ik.step(y)  # lost after 3 frames: Kabsch again
    assert again.status == "reinit" and again.error_m < 1e-3
    assert ik.step(y).status == "tracked"
    ik.reset()
    assert not ik.tracking and ik.last is None
    assert ik.step(y).status == "reinit"


def test_error_jump_triggers_kabsch_reinit(hand):
    """A hand that teleports (turned half round) is recovered within the frame."""
    g = torch.Generator().manual_seed(10)
    euler, _ = random_pose(hand, 1, g, torch.float32)
    euler = 0.3 * euler
    a = hand(hand.euler_to_pose(euler, torch.zeros(1, 3))).keypoints[0].double().numpy()
    b = hand(hand.euler_to_pose(euler, torch.tensor([[0.0, math.pi * 0.9, 0.0]])), torch.tensor([0.3, 0, 0]))
    b = b.keypoints[0].double().numpy()
    ik = StreamingIK(hand)
    ik.step(a)
    assert ik.step(a).status == "tracked"
    r = ik.step(b)
    assert r.status == "reinit" and r.error_m < 1e-3


def test_bad_arguments(hand):
    with pytest.raises(GshoiError):
        StreamingIK(object())  # type: ignore[arg-type]
    with pytest.raises(ShapeError):
        StreamingIK(hand, np.zeros(10))
    with pytest.raises(GshoiError):
        StreamingIK(hand, np.full(21, np.nan))
    with pytest.raises(GshoiError):
        StreamingIK(hand, iterations=0)
    with pytest.raises(GshoiError):
        StreamingIK(hand, smooth=-1.0)
