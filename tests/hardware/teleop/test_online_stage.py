"""The online mode's worker: never waits, gives each frame its own correction once, carries one
only over a short gap, drops reset results, survives a failing denoiser."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from helpers import wait_until

from hardware.teleop.online import OnlineStage

KP = np.random.default_rng(3).normal(size=(21, 3)) * 0.03


def wait_for(cond, timeout: float = 5.0) -> None:
    assert wait_until(cond, timeout), "timed out"


def test_the_worker_never_blocks_and_each_result_is_its_own_frame():
    def slow(kp, t):
        time.sleep(0.03)
        return kp + 1e-3 * t  # the result says which frame it was computed from

    stage = OnlineStage(slow, max_carry_s=0.0)
    try:
        worst, got = 0.0, {}
        for k in range(1, 41):
            t = 0.005 * k
            live = KP + k
            a = time.perf_counter()
            stage.submit(live, t, key=k)
            res = stage.result(k)  # the loop asks for the frame it is on
            if res is not None:
                got[k] = res
            worst = max(worst, time.perf_counter() - a)
            time.sleep(0.005)
        wait_for(lambda: stage.counts["results"] >= 6)
        assert worst < 0.01  # the control thread never waited for the 30 ms denoiser
        for key, (corr, carried) in got.items():  # each result is its own frame's correction
            assert not carried
            np.testing.assert_allclose(corr, np.full((21, 3), 1e-3 * 0.005 * key), atol=1e-12)
        s = stage.stats()
        assert s["superseded"] > 0  # newest-only: frames came faster than the denoiser
        assert s["results"] + s["superseded"] <= s["submitted"] == 40
        assert s["applied"] == len(got) and s["applied"] <= s["results"] and s["carried"] == 0
        assert s["compute_p50_ms"] >= 30 and s["latency_p99_ms"] >= s["compute_p50_ms"]
    finally:
        stage.close()


def test_a_result_is_given_once_and_only_for_its_frame():
    stage = OnlineStage(lambda kp, t: kp + 0.01, synchronous=True)
    stage.submit(KP, 0.0, key=7)
    assert stage.result(6) is None  # another frame's
    corr, carried = stage.result(7)
    np.testing.assert_allclose(corr, np.full((21, 3), 0.01), atol=1e-12)
    assert not carried and stage.result(7) is None  # once


@pytest.mark.parametrize("gap", [0.01, 0.1])
def test_a_result_that_comes_after_a_newer_frame_is_carried_only_over_a_short_gap(gap):
    gate, gate2 = threading.Event(), threading.Event()

    def fn(kp, t):
        (gate if t == 0.0 else gate2).wait(5)  # frame 1 is still on when frame 2 arrives
        return kp + 0.01 + t

    stage = OnlineStage(fn, max_carry_s=0.02)
    try:
        stage.submit(KP, 0.0, key=1)
        time.sleep(0.05)
        stage.submit(KP, gap, key=2)
        gate.set()
        wait_for(lambda: stage.counts["results"] >= 1)
        res = stage.result(2)
        if gap <= 0.02:  # frame 1's correction, carried onto frame 2
            np.testing.assert_allclose(res[0], np.full((21, 3), 0.01), atol=1e-12)
            assert res[1] and stage.counts["carried"] == 1
        else:  # too old for frame 2: dropped
            assert res is None and stage.counts["late"] == 1
        gate2.set()
        wait_for(lambda: stage.counts["results"] == 2)
        corr, carried = stage.result(2)  # then frame 2's own
        np.testing.assert_allclose(corr, np.full((21, 3), 0.01 + gap), atol=1e-12)
        assert not carried and stage.result(1) is None
    finally:
        gate.set()
        gate2.set()
        stage.close()


def test_reset_drops_the_pending_result_and_resets_the_denoiser_first():
    events = []

    class Fn:
        def __call__(self, kp, t):
            events.append(("step", t))
            return kp + 0.02

        def reset(self):
            events.append(("reset",))

    stage = OnlineStage(Fn(), synchronous=True)
    stage.submit(KP, 0.0, key=1)
    stage.reset()
    assert stage.result(1) is None  # from before the reset
    stage.submit(KP, 0.1, key=2)
    np.testing.assert_allclose(stage.result(2)[0], np.full((21, 3), 0.02), atol=1e-12)
    assert events == [("step", 0.0), ("reset",), ("step", 0.1)]

    gate = threading.Event()

    def hang(kp, t):
        gate.wait(5)
        return kp + 0.02

    live = OnlineStage(hang)
    try:
        live.submit(KP, 0.0, key=1)
        time.sleep(0.02)
        live.reset()  # while the worker computes frame 1
        gate.set()
        time.sleep(0.1)
        assert live.result(1) is None and live.counts["results"] == 0
    finally:
        gate.set()
        live.close()


@pytest.mark.parametrize("bad", ["raise", "nan", "shape"])
def test_a_failing_denoiser_is_counted_and_its_frame_stays_undenoised(bad):
    def fn(kp, t):
        if t >= 1.0:
            if bad == "raise":
                raise RuntimeError("CUDA out of memory")
            return np.full_like(kp, np.nan) if bad == "nan" else kp[:5]
        return kp + 0.01

    stage = OnlineStage(fn, synchronous=True)
    stage.submit(KP, 0.5, key=1)
    assert stage.result(1) is not None
    for k in range(3):
        stage.submit(KP, 1.0 + k, key=2 + k)
        assert stage.result(2 + k) is None
    s = stage.stats()
    assert s["failures"] == 3 and s["last_error"] and s["applied"] == 1


def test_clear_forgets_the_samples_only():
    from hardware.teleop.timing import Ring, StageTimes

    r = Ring(4)
    for v in (1.0, 2.0, 3.0, 4.0, 5.0):
        r.add(v)
    r.clear()
    assert r.values().size == 0 and r.percentiles() == [None, None]
    r.add(7.0)
    assert r.values().tolist() == [7.0]
    st = StageTimes(("ik",))
    st.add("ik", 0.001)
    st.clear()
    assert st.summary()["ik"]["count"] == 0
