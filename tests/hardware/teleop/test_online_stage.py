"""The online mode's worker: never waits, carries the newest correction, drops stale and reset ones."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from hardware.teleop.online import OnlineStage

KP = np.random.default_rng(3).normal(size=(21, 3)) * 0.03


def offset(t: float) -> np.ndarray:
    """The stand-in denoiser's correction for the frame at time t (a different one per frame)."""
    return np.full((21, 3), 1e-3 * t)


def wait_for(cond, timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.002)


def test_the_worker_never_blocks_and_carries_the_newest_correction_onto_the_live_frame():
    def slow(kp, t):
        time.sleep(0.03)
        return kp + offset(t)

    stage = OnlineStage(slow, max_age_s=10.0)
    try:
        worst, outs = 0.0, []
        for k in range(40):
            t = 1.0 + 0.005 * k
            live = KP + k  # every frame differs, so a sent-back old frame would show
            a = time.perf_counter()
            outs.append((t, live, stage(live, t)))
            worst = max(worst, time.perf_counter() - a)
            time.sleep(0.005)
        wait_for(lambda: stage.counts["results"] >= 2)
        assert worst < 0.01  # the control thread never waited for the 30 ms denoiser
        applied = 0
        for t, live, out in outs:
            corr = out - live
            if np.allclose(corr, 0):
                continue
            applied += 1
            t_r = corr[0, 0] / 1e-3  # the result's frame time, read back from its correction
            np.testing.assert_allclose(corr, offset(t_r), atol=1e-12)
            # the correction of a frame that was submitted no later than this one
            assert any(abs(t_r - tt) < 1e-6 and tt <= t for tt, _, _ in outs)
        s = stage.stats()
        assert applied == s["applied"] > 0 and s["superseded"] > 0  # newest-only: frames were skipped
        assert s["results"] + s["superseded"] <= s["submitted"]
        assert s["compute_p50_ms"] >= 30 and s["latency_p99_ms"] >= s["compute_p50_ms"]
        assert 0 <= s["age_p50_ms"] <= s["age_p99_ms"]
    finally:
        stage.close()


def test_a_stale_correction_is_not_applied():
    gate = threading.Event()
    calls = []

    def fn(kp, t):
        calls.append(t)
        if len(calls) > 1:
            gate.wait(5)  # the denoiser hangs after its first frame
        return kp + 0.01

    stage = OnlineStage(fn, max_age_s=0.1)
    try:
        stage(KP, 0.0)
        wait_for(lambda: stage.counts["results"] == 1)
        np.testing.assert_allclose(stage(KP, 0.05), KP + 0.01)  # 50 ms old: applied
        np.testing.assert_array_equal(stage(KP, 0.5), KP)  # 500 ms old: the frame goes on as it is
        assert stage.counts["stale"] == 1 and stage.counts["applied"] == 1
    finally:
        gate.set()
        stage.close()


def test_reset_drops_the_old_correction_and_resets_the_denoiser_first():
    events = []

    class Fn:
        def __call__(self, kp, t):
            events.append(("step", t))
            return kp + 0.02

        def reset(self):
            events.append(("reset",))

    stage = OnlineStage(Fn(), synchronous=True)
    np.testing.assert_allclose(stage(KP, 0.0), KP + 0.02)
    stage.reset()
    np.testing.assert_allclose(stage(KP, 0.1), KP + 0.02)  # inline: its own, new result
    assert events == [("step", 0.0), ("reset",), ("step", 0.1)]

    gate = threading.Event()

    def hang_after_first(kp, t):
        if t > 0:
            gate.wait(5)
        return kp + 0.02

    live = OnlineStage(hang_after_first)
    try:
        live(KP, 0.0)
        wait_for(lambda: live.counts["results"] == 1)
        live.reset()
        np.testing.assert_array_equal(live(KP, 0.01), KP)  # the pre-reset correction is gone
    finally:
        gate.set()
        live.close()


@pytest.mark.parametrize("bad", ["raise", "nan", "shape"])
def test_a_failing_denoiser_is_counted_and_its_frame_goes_on_undenoised(bad):
    def fn(kp, t):
        if t >= 1.0:
            if bad == "raise":
                raise RuntimeError("CUDA out of memory")
            return np.full_like(kp, np.nan) if bad == "nan" else kp[:5]
        return kp + 0.01

    stage = OnlineStage(fn, synchronous=True, max_age_s=0.5)
    np.testing.assert_allclose(stage(KP, 0.9), KP + 0.01)
    for k in range(3):
        out = stage(KP, 1.0 + k)  # the last good correction is ≥ 0.1 s old, then stale
        assert np.isfinite(out).all()
    s = stage.stats()
    assert s["failures"] == 3 and s["last_error"] and s["stale"] >= 2
