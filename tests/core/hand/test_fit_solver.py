"""fit_pose's solver: the analytic Jacobian against autodiff and finite differences, the
block-banded solve against a dense one, and what each smoothness weight acts on."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import random_euler
from synthetic_mano import make_model, write

from gshoi.errors import GshoiError
from gshoi.hand import OpenHand
from gshoi.hand.fit import (
    Smoothness,
    difference_bands,
    fit_pose,
    make_linearizer,
    smoothness_weights,
)


def random_params(hand, n: int, g: torch.Generator, spill: float = 0.2) -> torch.Tensor:
    """[n, 51] float64: random axis-angle, translation and Euler angles, some past the limits."""
    e = random_euler(hand, n, g, dtype=torch.float64)
    e = e + spill * torch.randn(e.shape, generator=g, dtype=torch.float64) * (
        torch.rand(e.shape, generator=g) < 0.1
    )
    go = torch.randn(n, 3, generator=g, dtype=torch.float64)
    return torch.cat([go, 0.1 * torch.randn(n, 3, generator=g, dtype=torch.float64), e.reshape(n, 45)], -1)


def problem(hand, B: int, F: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    x = random_params(hand, B * F, g)
    y = 0.1 * torch.randn(B, F, 21, 3, generator=g, dtype=torch.float64)
    conf = torch.rand(B, F, 21, generator=g, dtype=torch.float64)
    conf[:, :, 3] = 0.0  # a missing keypoint
    shape = 0.1 * torch.randn(B, 21, generator=g, dtype=torch.float64)
    return x.numpy(), y, conf, shape


@pytest.mark.parametrize("side", ["right", "left"])
def test_analytic_normal_equations_match_autodiff(side):
    hand = OpenHand(side=side)
    x, y, conf, shape = problem(hand, 2, 4, seed=0)
    ca, Ha, ga = make_linearizer("analytic", hand, y, conf, shape, 0.05, 1e-4)(x, True)
    cj, Hj, gj = make_linearizer("jvp", hand, y, conf, shape, 0.05, 1e-4)(x, True)
    # The kernel's float64 constants are rebuilt from the model's float32 ones: ~1e-8 apart.
    np.testing.assert_allclose(ca, cj, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(Ha, Hj, rtol=0, atol=1e-8 * np.abs(Hj).max())
    np.testing.assert_allclose(ga, gj, rtol=0, atol=1e-8 * np.abs(gj).max())
    assert np.abs(Ha[:, :3, :3]).max() > 1e-3  # the global-rotation block is not trivially zero


def test_analytic_gradient_and_gauss_newton_matrix_match_finite_differences(hand):
    x, y, conf, shape = problem(hand, 1, 3, seed=1)
    lin = make_linearizer("analytic", hand, y, conf, shape, 0.05, 1e-4)
    _, _, g = lin(x, True)
    eps = 1e-6
    num = np.empty_like(x)
    for i in range(x.shape[1]):  # cost = ‖r‖², ∇cost = 2 Jᵀr = −2 g
        d = np.zeros_like(x)
        d[:, i] = eps
        num[:, i] = (lin(x + d, False)[0] - lin(x - d, False)[0]) / (2 * eps)
    np.testing.assert_allclose(-2 * g, num, rtol=0, atol=1e-6 * np.abs(num).max())
    # At a zero-residual point (targets = FK(x), no limit/prior terms) the cost's Hessian is
    # exactly 2 JᵀJ: compare along random directions.
    kp = torch.as_tensor(hand_keypoints(hand, x, shape[0]))
    lin0 = make_linearizer(
        "analytic", hand, kp.unsqueeze(0), torch.ones(1, 3, 21, dtype=torch.float64), shape, 0.0, 0.0
    )
    c0, H, _ = lin0(x, True)
    assert c0.max() < 1e-14
    rng = np.random.default_rng(0)
    for _ in range(5):
        v = rng.normal(size=x.shape)
        h = 1e-4
        second = (lin0(x + h * v, False)[0] + lin0(x - h * v, False)[0]) / h**2  # ≈ 2 vᵀHv per frame
        want = 2 * np.einsum("fi,fij,fj->f", v, H, v)
        np.testing.assert_allclose(second, want, rtol=1e-5)


def hand_keypoints(hand, x: np.ndarray, shape: torch.Tensor) -> np.ndarray:
    """FK keypoints [F, 21, 3] of parameters x [F, 51] through the torch model."""
    xt = torch.as_tensor(x)
    pose = hand.euler_to_pose(xt[:, 6:].reshape(-1, 15, 3), xt[:, :3])
    return hand(pose, xt[:, 3:6], shape.expand(len(x), -1)).keypoints.numpy()


@pytest.mark.parametrize(("F", "order"), [(1, 1), (2, 2), (5, 1), (6, 2)])
def test_band_solve_matches_a_dense_solve(F, order):
    from gshoi.hand._fit_numba import band_solve

    rng = np.random.default_rng(F + order)
    n = 51
    A = rng.normal(size=(F, n, 2 * n))
    D = np.einsum("fik,fjk->fij", A, A) / n + 0.1 * np.eye(n)
    W2 = rng.uniform(0.0, 3.0, n)
    Dp, bands = difference_bands(F, order)
    g = rng.normal(size=(F, n))
    x = np.zeros((F, n))
    assert band_solve(D, W2, bands, g, x)
    dense = np.zeros((F * n, F * n))
    for f in range(F):
        dense[f * n : (f + 1) * n, f * n : (f + 1) * n] = D[f]
    dense += np.kron(Dp.T @ Dp, np.diag(W2))
    np.testing.assert_allclose(x.reshape(-1), np.linalg.solve(dense, g.reshape(-1)), rtol=1e-9, atol=1e-9)
    D[0] = -np.eye(n)  # not positive definite: reported, not solved
    assert not band_solve(D, W2, bands, g, x)


def test_metric_weights_are_the_keypoint_motion(hand):
    shape = torch.zeros(1, 21, dtype=torch.float64)
    W2 = smoothness_weights(hand, shape, Smoothness(trans=2.0, rot=3.0, fingers=0.5), "analytic")[0]
    np.testing.assert_allclose(W2[3:6], 4.0 * 21)  # every keypoint moves with the wrist
    rest = hand.rest_keypoints().double().numpy()
    r2 = ((rest - rest[0]) ** 2).sum()
    np.testing.assert_allclose(W2[:3], 9.0 * 2 / 3 * r2, rtol=1e-6)  # ⅔ Σ‖p − wrist‖²
    # The index DIP (Euler columns 6 + 3·2) moves only the index tip.
    tip, dip = rest[8], rest[7]
    np.testing.assert_allclose(W2[12:15], 0.25 * 2 / 3 * ((tip - dip) ** 2).sum(), rtol=1e-6)
    legacy = smoothness_weights(hand, shape, Smoothness.legacy(0.3), "analytic")[0]
    np.testing.assert_allclose(legacy, 0.09)


def test_analytic_and_autodiff_fits_agree(hand):
    g = torch.Generator().manual_seed(5)
    F = 6
    pose = hand.euler_to_pose(random_euler(hand, F, g), torch.randn(F, 3, generator=g) * 0.3)
    kp = hand(pose, 0.05 * torch.randn(F, 3, generator=g)).keypoints + 0.003 * torch.randn(
        F, 21, 3, generator=g
    )
    kp = kp.double()
    for smooth in (Smoothness.legacy(0.1), Smoothness(1.0, 1.0, 0.5)):
        a = fit_pose(hand, kp, smooth=smooth, iterations=15, jacobian="analytic")
        j = fit_pose(hand, kp, smooth=smooth, iterations=15, jacobian="jvp")
        assert a.iterations == j.iterations
        torch.testing.assert_close(a.trans, j.trans, atol=1e-7, rtol=0)
        torch.testing.assert_close(a.euler, j.euler, atol=1e-6, rtol=0)


def _static_track(hand, F: int):
    e = torch.zeros(F, 15, 3)
    e[:, :, 2] = 0.4 * hand.limits[:, 2, 1]
    return e, torch.tensor([0.3, -0.2, 0.1]).expand(F, 3)


def _jitter(v: torch.Tensor) -> float:
    """Mean norm of the second difference over frames of v [F, ...]."""
    return float((v[2:] - 2 * v[1:-1] + v[:-2]).flatten(1).norm(dim=-1).mean())


def test_translation_jitter_is_smoothed_by_the_translation_weight_only(hand):
    F = 20
    g = torch.Generator().manual_seed(6)
    e, go = _static_track(hand, F)
    trans = torch.tensor([0.0, 0.01, 0.3]) + 0.01 * torch.randn(F, 3, generator=g)  # 10 mm jitter
    kp = hand(hand.euler_to_pose(e, go), trans).keypoints
    free = fit_pose(hand, kp)
    by_trans = fit_pose(hand, kp, smooth=Smoothness(trans=3.0))
    by_fingers = fit_pose(hand, kp, smooth=Smoothness(fingers=3.0))
    by_rot = fit_pose(hand, kp, smooth=Smoothness(rot=3.0))
    j0 = _jitter(free.trans)
    assert _jitter(by_trans.trans) < 0.1 * j0
    assert _jitter(by_fingers.trans) > 0.95 * j0
    # The global rotation can absorb a little of a translation only at the cost of the
    # fingers' fit, so the rotation weight leaves it almost unsmoothed too.
    assert _jitter(by_rot.trans) > 0.9 * j0


def test_finger_jitter_is_smoothed_by_the_finger_weight_only(hand):
    F = 20
    g = torch.Generator().manual_seed(7)
    e, go = _static_track(hand, F)
    e = e.clone()
    e[:, :, 2] += 0.15 * torch.randn(F, 15, generator=g)  # flexion jitter, global pose fixed
    kp = hand(hand.euler_to_pose(e, go), torch.zeros(F, 3)).keypoints
    free = fit_pose(hand, kp)
    by_fingers = fit_pose(hand, kp, smooth=Smoothness(fingers=3.0))
    by_trans = fit_pose(hand, kp, smooth=Smoothness(trans=3.0, rot=3.0))
    # The jitter is in the flexion angles; the unsmoothed fit also spreads some of it into the
    # thumb CMC's barely observable twist and abduction, which any smoothing damps, so compare the
    # flexion angles that carry it.
    j0 = _jitter(free.euler[..., 2])
    assert _jitter(by_fingers.euler[..., 2]) < 0.2 * j0
    assert _jitter(by_trans.euler[..., 2]) > 0.9 * j0


def test_second_order_smoothness_keeps_constant_velocity_motion(hand):
    # A hand gliding at 7 mm/frame and bending at a constant rate: the acceleration penalty
    # costs nothing there, so even a strong one fits exactly; the velocity penalty lags.
    F = 15
    e, go = _static_track(hand, F)
    e = e.clone()
    e[:, :, 2] = torch.linspace(0.1, 0.6, F).unsqueeze(-1) * hand.limits[:, 2, 1]
    trans = torch.tensor([0.0, 0.0, 0.3]) + torch.arange(F).unsqueeze(-1) * torch.tensor([0.007, 0.0, 0.0])
    kp = hand(hand.euler_to_pose(e, go), trans).keypoints
    accel = fit_pose(hand, kp, smooth=Smoothness(10.0, 10.0, 10.0, order=2))
    vel = fit_pose(hand, kp, smooth=Smoothness(10.0, 10.0, 10.0, order=1))
    assert float(accel.keypoint_error.max()) < 2e-4
    assert float(vel.keypoint_error.mean()) > 10 * float(accel.keypoint_error.mean())


def test_other_hand_models_use_autodiff(tmp_path):
    from gshoi.hand.mano import ManoHand

    mano = ManoHand(write(tmp_path / "MANO_RIGHT.pkl", make_model(0)))
    g = torch.Generator().manual_seed(8)
    pose = 0.15 * torch.randn(3, 16, 3, generator=g)
    kp = mano(pose, 0.05 * torch.randn(3, 3, generator=g)).keypoints.unsqueeze(0)  # one 3-frame track
    res = fit_pose(mano, kp, smooth=Smoothness(trans=1.0), iterations=10)
    ref = fit_pose(mano, kp, smooth=Smoothness(trans=1.0), iterations=10, jacobian="jvp")
    torch.testing.assert_close(res.pose, ref.pose, atol=0, rtol=0)
    free = fit_pose(mano, kp.transpose(0, 1))  # three independent frames
    assert float(free.keypoint_error.max()) < 3e-3
    with pytest.raises(GshoiError):
        fit_pose(mano, kp.unsqueeze(1), jacobian="analytic")


def test_bad_smoothness_arguments(hand):
    kp = hand(torch.zeros(2, 16, 3)).keypoints
    with pytest.raises(GshoiError):
        fit_pose(hand, kp, smooth_weight=0.1, smooth=Smoothness(trans=1.0))
    with pytest.raises(GshoiError):
        Smoothness(order=3)
    with pytest.raises(GshoiError):
        Smoothness(trans=-1.0)
    with pytest.raises(GshoiError):
        fit_pose(hand, kp, jacobian="numeric")
