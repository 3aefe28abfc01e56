"""The One Euro filter against its definition (Casiez et al., CHI 2012)."""

from __future__ import annotations

import math

import numpy as np

from hardware.teleop.oneeuro import HandOneEuro, OneEuroFilter


def test_a_constant_signal_passes_unchanged():
    f = OneEuroFilter(0.5, 5.0)
    x = np.array([0.3, -1.2, 7.0])
    for k in range(200):
        assert np.array_equal(f(x, k / 120.0), x)


def test_step_response_with_beta_zero_is_the_first_order_low_pass_at_min_cutoff():
    fc, dt = 0.5, 1.0 / 120.0
    f = OneEuroFilter(min_cutoff=fc, beta=0.0)
    f(0.0, 0.0)
    tau = 1.0 / (2 * math.pi * fc)
    alpha = 1.0 / (1.0 + tau / dt)
    for n in range(1, 600):
        y = float(f(1.0, n * dt))
        assert math.isclose(y, 1.0 - (1.0 - alpha) ** n, rel_tol=1e-12, abs_tol=1e-15)
        # …which approximates the continuous low-pass 1 − exp(−t/τ) (to O(dt/τ))
        assert abs(y - (1.0 - math.exp(-n * dt / tau))) < 2 * dt / tau


def test_beta_raises_the_cutoff_with_speed_so_a_fast_ramp_lags_less():
    dt = 1.0 / 120.0
    slow, fast = OneEuroFilter(0.5, 0.0), OneEuroFilter(0.5, 5.0)
    for n in range(240):
        t = n * dt
        ys, yf = slow(2.0 * t, t), fast(2.0 * t, t)
    lag_slow, lag_fast = 2.0 * t - float(ys), 2.0 * t - float(yf)
    assert lag_fast < 0.2 * lag_slow and lag_fast > 0


def test_nonfinite_samples_and_repeated_timestamps_leave_the_state_alone():
    f = OneEuroFilter(1.0, 1.0)
    f(np.array([1.0, 2.0]), 0.0)
    y1 = f(np.array([1.5, 2.5]), 0.01)
    assert np.array_equal(f(np.array([np.nan, 0.0]), 0.02), y1)
    assert np.array_equal(f(np.array([9.0, 9.0]), 0.01), y1)  # dt = 0
    ref = OneEuroFilter(1.0, 1.0)
    ref(np.array([1.0, 2.0]), 0.0)
    ref(np.array([1.5, 2.5]), 0.01)
    assert np.array_equal(f(np.array([2.0, 3.0]), 0.03), ref(np.array([2.0, 3.0]), 0.03))


def test_hand_filter_keeps_the_fingers_with_a_moving_wrist():
    rng = np.random.default_rng(0)
    hand = rng.normal(0, 0.05, (21, 3))
    f = HandOneEuro(0.5, 5.0, 1.0)
    for n in range(100):
        t = n / 120.0
        out = f(hand + np.array([t, 0.0, 0.0]), t)
    rel = out[1:] - out[0]
    assert np.allclose(rel, hand[1:] - hand[0], atol=1e-12)  # the fingers' shape is constant
    assert 0 < out[0, 0] - hand[0, 0] < 99 / 120.0  # the wrist lags a little
