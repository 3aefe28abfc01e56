"""The retargeter's numba kernel against its numpy reference (``LeapRetargeter(solver="numpy")``).

Stated tolerance: on random hand motion, the two solvers' outputs agree within 1e-8 rad on every
frame (the same iteration on the same residuals; only floating-point rounding differs).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gshoi.errors import GshoiError
from hardware.retarget import LeapRetargeter, RetargetConfig
from hardware.robots import leap_hand
from hardware.robots._retarget_numba import chain_points, residuals

TOL_RAD = 1e-8


def random_motion(hand, rng: np.random.Generator, frames: int, knots: int = 5) -> np.ndarray:
    """[frames, 21, 3] keypoints of a smooth random hand motion: Euler angles drawn inside the
    hand model's limits at ``knots`` key frames, linearly blended, with a random moving global
    orientation and position, plus 1 mm tracker noise."""
    lim = hand.limits.double().numpy()  # [15, 3, 2]
    key = lim[..., 0] + rng.random((knots, 15, 3)) * (lim[..., 1] - lim[..., 0])
    go_key = rng.normal(size=(knots, 3))
    tr_key = rng.normal(scale=0.1, size=(knots, 3))
    s = np.linspace(0, knots - 1, frames)
    i = np.minimum(s.astype(int), knots - 2)
    w = (s - i)[:, None]
    euler = key[i] * (1 - w[..., None]) + key[i + 1] * w[..., None]
    go = go_key[i] * (1 - w) + go_key[i + 1] * w
    tr = tr_key[i] * (1 - w) + tr_key[i + 1] * w
    pose = hand.euler_to_pose(
        torch.as_tensor(euler, dtype=torch.float32), torch.as_tensor(go, dtype=torch.float32)
    )
    kp = hand(pose, torch.as_tensor(tr, dtype=torch.float32)).keypoints.double().numpy()
    return kp + rng.normal(scale=1e-3, size=kp.shape)


CONFIGS = {
    "default": RetargetConfig(),
    "pairs_always": RetargetConfig(pair_weight=0.5, regularization=1e-2),
    "no_vectors_no_pinch": RetargetConfig(vector_weight=0.0, pinch_distance=0.0, filter_alpha=1.0),
    "tight_limits": RetargetConfig(
        joint_limits={"index_mcp": (0.2, 0.6), "thumb_ipl": (-0.1, 0.3), "middle_abd": (-0.05, 0.05)},
        iterations=12,
    ),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_kernel_matches_numpy_reference_on_random_motion(hand, name):
    rng = np.random.default_rng(sum(map(ord, name)))
    kps = random_motion(hand, rng, 150)
    kps[40:45, 8] = np.nan  # a lost index tip: that finger holds
    ref = LeapRetargeter(CONFIGS[name], solver="numpy")
    fast = LeapRetargeter(CONFIGS[name])
    worst, warm, bounded = 0.0, 0, 0
    for k, kp in enumerate(kps):
        if k == 100:  # a cold start mid-stream (as after a hold): both solve it with numpy
            ref.reset()
            fast.reset()
        q_ref, q_fast = ref.retarget(kp), fast.retarget(kp)
        assert ref.last_info["iterations"] == fast.last_info["iterations"], k
        np.testing.assert_allclose(fast.last_info["tip_error_m"], ref.last_info["tip_error_m"], atol=1e-9)
        worst = max(worst, float(np.abs(q_fast - q_ref).max()))
        warm += not fast.last_info["cold"]
        lo, hi = fast.limits[:, 0], fast.limits[:, 1]
        bounded += bool(((q_fast <= lo + 1e-9) | (q_fast >= hi - 1e-9)).any())
    assert worst < TOL_RAD, worst
    assert warm == len(kps) - 2  # every frame but the two cold starts went through the kernel
    if name == "tight_limits":
        assert bounded > 20  # the projection onto the bounds was exercised


def _kernel_args(rt: LeapRetargeter, tg: dict):
    k = rt._kernel
    return (
        k["perm"], k["points"], k["axes"], k["tips"], tg["tips"], tg["tip_w"], k["vec_pt"],
        tg["vecs"], tg["vec_w"], k["thumb"], k["pairs"], tg["pairs"], tg["pair_w"],
    )  # fmt: skip


def test_kernel_forward_kinematics_matches_chain_hand():
    rng = np.random.default_rng(3)
    robot = leap_hand()
    rt = LeapRetargeter()
    k = rt._kernel
    lo, hi = robot.limits[:, 0], robot.limits[:, 1]
    for q in lo + rng.random((20, 16)) * (hi - lo):
        pts = np.empty((4, 5, 3))
        ax = np.empty((4, 4, 3))
        chain_points(q, k["perm"], k["points"], k["axes"], k["tips"], pts, ax)
        np.testing.assert_allclose(pts, robot.link_points(q[None])[0], atol=1e-12)
        np.testing.assert_allclose(ax, robot.forward(q[None]).axes[0], atol=1e-12)


def test_kernel_jacobian_matches_finite_differences(hand):
    rng = np.random.default_rng(5)
    rt = LeapRetargeter(RetargetConfig(pair_weight=0.7, regularization=0.3))
    kp = random_motion(hand, rng, 2)[0]
    tg = rt.targets(rt.human_frame(kp))
    q = rt.limits[:, 0] + rng.random(16) * (rt.limits[:, 1] - rt.limits[:, 0])
    anchor = q + rng.normal(scale=0.1, size=16)
    R = 3 * 4 + 3 * 4 + 3 * 3 + 16
    pts, ax = np.empty((4, 5, 3)), np.empty((4, 4, 3))

    def res(x):
        r, J = np.empty(R), np.empty((R, 16))
        residuals(x, anchor, rt.config.regularization, *_kernel_args(rt, tg), pts, ax, r, J)
        return r, J

    r0, J0 = res(q)
    h = 1e-6
    num = np.stack([(res(q + h * e)[0] - res(q - h * e)[0]) / (2 * h) for e in np.eye(16)], 1)
    np.testing.assert_allclose(J0, num, atol=1e-7)
    # and the residuals themselves are those of the numpy reference, in the same layout
    r_np, J_np = rt._residuals(q[None], tg, anchor[None])
    np.testing.assert_allclose(r0, r_np[0], atol=1e-14)
    np.testing.assert_allclose(J0, J_np[0], atol=1e-14)


def test_unknown_solver_is_an_error():
    with pytest.raises(GshoiError, match="solver"):
        LeapRetargeter(solver="torch")
