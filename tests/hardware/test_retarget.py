"""LEAP hand kinematic model and human → LEAP retargeting."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
import yaml

from gshoi.errors import FileFormatError, GshoiError, ShapeError
from gshoi.geometry import axis_angle_to_matrix
from gshoi.hand import OpenHand
from gshoi.hand.anatomy import rest_skeleton
from gshoi.hand.poses import named_pose
from gshoi.hand.topology import FINGER_KEYPOINTS, KEYPOINT_NAMES
from hardware.constants import LEAP_JOINT_NAMES
from hardware.retarget import LeapRetargeter, RetargetConfig
from hardware.robots import LEAP_LIMITS, LEAP_YAML, TIP_NAMES, fingertips, leap_hand, parse_robot_spec
from hardware.robots.chain import ChainHand

REST = np.asarray(rest_skeleton()[0], dtype=np.float64)  # built-in hand, canonical frame
LO, HI = LEAP_LIMITS[:, 0], LEAP_LIMITS[:, 1]


@pytest.fixture(scope="module")
def leap_yaml() -> dict:
    return yaml.safe_load(LEAP_YAML.read_text())


def random_q(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    shape = (16,) if n is None else (n, 16)
    return LO + rng.random(shape) * (HI - LO)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return axis_angle_to_matrix(torch.as_tensor(rng.normal(size=3) * 1.5)).numpy()


def human_from_robot(rt: LeapRetargeter, q: np.ndarray) -> np.ndarray:
    """[21, 3] human keypoints whose retargeting targets are exactly the robot's vectors at q.

    The palm keypoints sit at the built-in hand's rest pose (so the estimated palm frame is the
    identity); every robot chain's tip goes to its human base keypoint + (robot tip − robot base
    point) / scale, and its second vector (MCP → PIP, thumb MCP → IP) likewise, as declared in
    the robot file. Built from the robot file, not from the retargeter's internals.
    """
    pts = leap_hand().link_points(q[None])[0]  # [4, 5, 3]
    kp = REST.copy()
    for c, ch in enumerate(leap_hand().spec.chains):
        s = rt.scales[c]
        base_pt, base_kp = ch.retarget_base
        base = np.zeros(3) if base_pt == "palm" else pts[c, 0]
        kp[KEYPOINT_NAMES.index(f"{ch.name}_tip")] = (
            kp[KEYPOINT_NAMES.index(base_kp)] + (pts[c, -1] - base) / s
        )
        (ra, rb), (ha, hb) = ch.retarget_vector
        a, b = ch.point_index(ra), ch.point_index(rb)
        kp[KEYPOINT_NAMES.index(hb)] = kp[KEYPOINT_NAMES.index(ha)] + (pts[c, b] - pts[c, a]) / s
    return kp


# -- the kinematic model ------------------------------------------------------------------


def test_joint_order_and_limits(leap_yaml):
    h = leap_hand()
    assert h.joint_names == LEAP_JOINT_NAMES and h.chain_names == TIP_NAMES
    assert LEAP_LIMITS.shape == (16, 2) and not LEAP_LIMITS.flags.writeable
    by_name = {j["name"]: j["limits"] for c in leap_yaml["chains"].values() for j in c["joints"]}
    np.testing.assert_allclose(LEAP_LIMITS, [by_name[n] for n in LEAP_JOINT_NAMES])
    assert (LO < 0).all() and (HI > 0).all()  # 0 = the flat hand is inside every range


def test_straight_hand_tips_equal_summed_links(leap_yaml):
    tips = fingertips(torch.zeros(1, 16, dtype=torch.float64))[0].numpy()
    for i, name in enumerate(TIP_NAMES):
        c = leap_yaml["chains"][name]
        expected = (np.sum([j["offset"] for j in c["joints"]], axis=0) + c["tip"]) * 1e-3
        np.testing.assert_allclose(tips[i], expected, atol=1e-12)
    # Fingers are straight lines along +x: MCP at 93 mm, links 38.1 + 15 + 36.1 + 48 mm.
    np.testing.assert_allclose(tips[:3, 0], 0.093 + 0.0381 + 0.015 + 0.0361 + 0.048, atol=1e-12)
    np.testing.assert_allclose(tips[:3, 2], [0.0454, 0.0, -0.0454], atol=1e-12)


def test_single_joint_moves_tip_on_circle_about_its_axis(leap_yaml):
    """One joint turned (others 0): the tip stays at its distance from the joint's axis line (from
    the YAML), keeps its position along the axis, and turns by exactly the angle, right-handed."""
    h = leap_hand()
    tips0 = fingertips(torch.zeros(1, 16, dtype=torch.float64))[0].numpy()
    for c, name in enumerate(TIP_NAMES):
        joints = leap_yaml["chains"][name]["joints"]
        points = np.cumsum([j["offset"] for j in joints], axis=0) * 1e-3
        for k, j in enumerate(joints):
            axis = np.asarray(j["axis"], dtype=float) / np.linalg.norm(j["axis"])
            lo, hi = j["limits"]
            for theta in np.linspace(lo, hi, 5):
                q = np.zeros(16)
                q[h.joint_names.index(j["name"])] = theta
                tip = fingertips(torch.as_tensor(q[None]))[0, c].numpy()
                v0, v1 = tips0[c] - points[k], tip - points[k]
                assert np.dot(v1, axis) == pytest.approx(np.dot(v0, axis), abs=1e-12)
                p0, p1 = v0 - np.dot(v0, axis) * axis, v1 - np.dot(v1, axis) * axis
                r = np.linalg.norm(p0)
                assert np.linalg.norm(p1) == pytest.approx(r, abs=1e-12)
                if r > 1e-6:
                    ang = np.arctan2(np.dot(np.cross(p0, p1), axis), np.dot(p0, p1))
                    assert ang == pytest.approx(theta, abs=1e-9)


def test_jacobian_matches_autograd_and_numpy_path():
    h = leap_hand()
    q = random_q(np.random.default_rng(3), 4)
    pts, jac = h.points_and_jacobian(q)  # numpy path
    qt = torch.as_tensor(q, dtype=torch.float64)
    auto = torch.autograd.functional.jacobian(lambda x: h.link_points(x).sum(0), qt)  # [C, P, 3, B, N]
    np.testing.assert_allclose(jac, auto.permute(3, 0, 1, 2, 4).numpy(), atol=1e-12)
    pts_t, jac_t = h.points_and_jacobian(qt)
    np.testing.assert_allclose(pts_t.numpy(), pts, atol=1e-14)
    np.testing.assert_allclose(jac_t.numpy(), jac, atol=1e-14)
    f32 = h.fingertips(qt.float())
    assert f32.dtype == torch.float32 and f32.shape == (4, 4, 3)


def test_robot_file_errors_name_the_field(leap_yaml, tmp_path):
    bad = yaml.safe_load(yaml.safe_dump(leap_yaml))
    del bad["chains"]["index"]["joints"][1]["axis"]
    with pytest.raises(FileFormatError, match=r"chains\.index\.joints\[1\]"):
        parse_robot_spec(bad, "x.yaml")
    bad = yaml.safe_load(yaml.safe_dump(leap_yaml))
    bad["chains"]["ring"]["joints"][0]["limits"] = [1.0, -1.0]
    with pytest.raises(FileFormatError, match=r"ring.*limits"):
        parse_robot_spec(bad, "x.yaml")
    with pytest.raises(GshoiError, match="differ from the expected joint order"):
        ChainHand(parse_robot_spec(leap_yaml, "x.yaml"), joint_order=LEAP_JOINT_NAMES[:-1] + ("nope",))


# -- retargeting ------------------------------------------------------------------------------


def test_roundtrip_random_robot_joints_within_2mm():
    """Random in-limit LEAP joints → fingertips → human keypoints → retarget → fingertips.

    200 seeded samples, cold starts, each human hand put at a random pose in space (and every
    fourth one mirrored and retargeted as a left hand). The pair (pinch) terms are off: their
    targets are the human's own thumb → tip vectors, which no placement of keypoints can make
    agree with the per-finger targets.
    """
    rt = LeapRetargeter(RetargetConfig(pair_weight=0.0, pinch_distance=0.0, filter_alpha=1.0))
    rng = np.random.default_rng(2024)
    errs = np.empty(200)
    for i in range(200):
        q = random_q(rng)
        kp = human_from_robot(rt, q) @ random_rotation(rng).T + rng.normal(size=3)
        side = "right"
        if i % 4 == 3:
            kp, side = kp * np.array([-1.0, 1.0, 1.0]), "left"
        rt.reset()
        q_rt = rt.retarget(kp, side=side)
        assert ((q_rt >= LO) & (q_rt <= HI)).all()
        errs[i] = np.linalg.norm(rt.fingertips(q_rt) - rt.fingertips(q), axis=1).max()
    mm = errs * 1e3
    logging.getLogger(__name__).info(
        "round trip: median %.4f mm, p95 %.4f mm, max %.4f mm", np.median(mm), np.percentile(mm, 95), mm.max()
    )
    assert mm.max() < 2.0, f"worst {mm.max():.2f} mm, p95 {np.percentile(mm, 95):.3f} mm"
    assert np.median(mm) < 0.05


def test_outputs_always_within_limits_even_for_garbage():
    lim = {"index_abd": (-0.2, 0.2), "thumb_cmc": (0.0, 1.0)}
    rt = LeapRetargeter(RetargetConfig(joint_limits=lim))
    lo, hi = rt.limits[:, 0], rt.limits[:, 1]
    assert lo[0] == -0.2 and hi[12] == 1.0
    rng = np.random.default_rng(7)
    inputs = [rng.normal(size=(21, 3)) * s for s in (1e-6, 0.05, 1.0, 50.0)]
    inputs += [np.zeros((21, 3)), np.full((21, 3), 1e300), REST * 10.0, REST[::-1].copy()]
    for kp in inputs * 3:
        q = rt.retarget(kp)
        assert q.shape == (16,) and np.isfinite(q).all()
        assert ((q >= lo - 1e-12) & (q <= hi + 1e-12)).all()


def test_nan_input_holds_last_output(hand):
    rt = LeapRetargeter()
    assert np.array_equal(rt.retarget(np.full((21, 3), np.nan)), rt.rest)  # before any valid frame
    kp = hand(named_pose(hand, "grasp")[None]).keypoints[0].double().numpy()
    q1 = rt.retarget(kp)
    for bad_index in (0, 5):  # the wrist; then two MCPs (too few left for a palm frame)
        bad = kp.copy()
        bad[bad_index] = np.nan
        if bad_index == 5:
            bad[9] = np.inf
            bad[13] = np.nan
        assert np.array_equal(rt.retarget(bad), q1)
        assert rt.last_info["held"]
    assert rt.stats()["held"] == 3
    # A lost index fingertip holds the index finger while the others follow a new pose.
    rt2 = LeapRetargeter(RetargetConfig(filter_alpha=1.0))
    rt2.retarget(kp)
    q_before = rt2._q.copy()
    fist = hand(named_pose(hand, "fist")[None]).keypoints[0].double().numpy()
    fist[FINGER_KEYPOINTS["index"][3]] = np.nan
    q2 = rt2.retarget(fist)
    np.testing.assert_allclose(q2[:4], q_before[:4], atol=1e-9)
    assert (q2[5:8] - q_before[5:8]).min() > 0.2  # middle finger curled into the fist


def test_warm_start_needs_fewer_iterations_and_less_time(hand):
    euler0 = hand.pose_to_euler(named_pose(hand, "open"))
    euler1 = hand.pose_to_euler(named_pose(hand, "grasp"))
    t = torch.linspace(0, 1, 60)[:, None, None]
    pose = hand.euler_to_pose(euler0 * (1 - t) + euler1 * t, torch.zeros(60, 3))
    kps = hand(pose).keypoints.double().numpy()
    warm, cold = LeapRetargeter(), LeapRetargeter()
    warm.retarget(kps[0])
    w_it, c_it, w_t, c_t = [], [], 0.0, 0.0
    for kp in kps[1:]:
        warm.retarget(kp)
        w_it.append(warm.last_info["iterations"])
        w_t += warm.last_info["solve_s"]
        cold.reset()
        cold.retarget(kp)
        c_it.append(cold.last_info["iterations"])
        c_t += cold.last_info["solve_s"]
        assert cold.last_info["cold"] and not warm.last_info["cold"]
    assert np.mean(w_it) < 0.5 * np.mean(c_it)
    assert w_t < c_t


def test_filter_reduces_jitter_on_noisy_constant_input(hand):
    kp = hand(named_pose(hand, "grasp")[None]).keypoints[0].double().numpy()
    rng = np.random.default_rng(11)
    noisy = kp + rng.normal(scale=0.002, size=(300, 21, 3))
    out = {}
    for alpha in (1.0, 0.3):
        rt = LeapRetargeter(RetargetConfig(filter_alpha=alpha))
        out[alpha] = np.stack([rt.retarget(k) for k in noisy])[50:]
    std_raw, std_f = out[1.0].std(0), out[0.3].std(0)
    moving = std_raw > 1e-4
    # An exponential filter passes α / (2 − α) of white-noise variance: std ratio ≈ 0.42 at 0.3.
    ratio = np.median(std_f[moving] / std_raw[moving])
    assert ratio < 0.6, ratio
    np.testing.assert_allclose(out[0.3].mean(0), out[1.0].mean(0), atol=0.05)


def test_named_poses_open_and_fist(hand):
    rt = LeapRetargeter()
    flex = [
        LEAP_JOINT_NAMES.index(f"{f}_{j}") for f in ("index", "middle", "ring") for j in ("mcp", "pip", "dip")
    ]
    go = torch.tensor([0.4, -1.2, 2.0])  # any hand orientation
    rt.reset()
    q_open = rt.retarget_pose(hand, named_pose(hand, "open", go), torch.tensor([0.3, -0.2, 0.5]))
    assert np.abs(q_open[flex]).max() < 0.15
    rt.reset()
    q_fist = rt.retarget_pose(hand, named_pose(hand, "fist", go))
    per_finger = q_fist[flex].reshape(3, 3)
    assert (per_finger[:, 0] > 0.8).all() and (per_finger.sum(1) > 2.5).all(), np.degrees(per_finger)


def test_retarget_pose_equals_retarget_of_its_keypoints(hand):
    pose = named_pose(hand, "pinch", torch.tensor([0.1, 0.2, 0.3]))
    trans = torch.tensor([0.05, 0.0, -0.1])
    a, b = LeapRetargeter(), LeapRetargeter()
    kp = hand(pose[None], trans[None]).keypoints[0].double().numpy()
    np.testing.assert_allclose(a.retarget_pose(hand, pose, trans), b.retarget(kp), atol=1e-9)


def test_left_hand_is_mirrored(hand):
    left = OpenHand(side="left")
    go = torch.tensor([0.2, 0.5, -0.3])
    q_right = LeapRetargeter().retarget_pose(hand, named_pose(hand, "grasp", go))
    q_left = LeapRetargeter().retarget_pose(left, named_pose(left, "grasp"))
    np.testing.assert_allclose(q_left, q_right, atol=2e-3)


def test_pinch_closes_the_robot_gap(hand):
    kp = hand(named_pose(hand, "pinch")[None]).keypoints[0].double().numpy()
    human_gap = np.linalg.norm(kp[8] - kp[4])
    assert human_gap < 0.02
    gaps = {}
    for name, cfg in (("on", RetargetConfig()), ("off", RetargetConfig(pinch_distance=0.0))):
        rt = LeapRetargeter(cfg)
        tips = rt.fingertips(rt.retarget(kp))
        gaps[name] = np.linalg.norm(tips[TIP_NAMES.index("index")] - tips[TIP_NAMES.index("thumb")])
    assert gaps["on"] < 0.6 * gaps["off"] and gaps["on"] < 0.025, gaps


def test_pinky_is_ignored(hand):
    kp = hand(named_pose(hand, "grasp")[None]).keypoints[0].double().numpy()
    moved = kp.copy()
    moved[list(FINGER_KEYPOINTS["pinky"][1:])] += np.array([0.02, -0.03, 0.01])  # PIP, DIP, tip
    np.testing.assert_array_equal(LeapRetargeter().retarget(kp), LeapRetargeter().retarget(moved))


def test_thumb_scale_hint_keeps_human_thumb_tips_reachable(hand):
    """The YAML's thumb retarget_scale (1.0): every named pose's thumb tip, scaled, lies in the
    LEAP thumb's workspace (sampled on a grid over its joint range), which 1.36 would not."""
    h = leap_hand()
    grid = np.stack(np.meshgrid(*[np.linspace(LO[i], HI[i], 14) for i in range(12, 16)]), -1).reshape(-1, 4)
    q = np.zeros((len(grid), 16))
    q[:, 12:] = grid
    ws = h.fingertips(q)[:, TIP_NAMES.index("thumb")]  # [G, 3]
    scale = h.spec.chains[TIP_NAMES.index("thumb")].retarget_scale
    dists = {}
    for s in (scale, 1.36):
        d = []
        for name in ("open", "fist", "pinch", "grasp", "point"):
            tip = hand(named_pose(hand, name)[None]).keypoints[0, 4].double().numpy()
            d.append(np.linalg.norm(ws - s * tip, axis=1).min())
        dists[s] = max(d)
    assert dists[scale] < 0.006 and dists[1.36] > 0.015, dists


def test_config_validation_and_yaml(tmp_path):
    for bad in (
        {"filter_alpha": 0.0},
        {"filter_alpha": 1.5},
        {"tip_weight": -1.0},
        {"iterations": 0},
        {"scale": "big"},
        {"scale": [1.0, -2.0]},
        {"joint_limits": {"index_abd": [0.5, 0.1]}},
    ):
        with pytest.raises(GshoiError):
            RetargetConfig(**bad)
    with pytest.raises(GshoiError, match="leaves the robot's range"):
        LeapRetargeter(RetargetConfig(joint_limits={"index_abd": (-2.0, 0.0)}))
    with pytest.raises(GshoiError, match="unknown joint"):
        LeapRetargeter(RetargetConfig(joint_limits={"pinky_mcp": (0.0, 0.1)}))
    with pytest.raises(GshoiError, match="4 chains"):
        LeapRetargeter(RetargetConfig(scale=(1.0, 1.0)))
    cfg = RetargetConfig(
        scale=(1.4, 1.3, 1.35, 1.0), filter_alpha=0.7, joint_limits={"thumb_ipl": (-0.5, 0.5)}
    )
    path = tmp_path / "rt.yaml"
    path.write_text(yaml.safe_dump({"retarget": cfg.to_dict()}))
    assert RetargetConfig.from_yaml(path) == cfg
    path.write_text(yaml.safe_dump({"filter_alpa": 0.5}))
    with pytest.raises(FileFormatError, match=r"rt\.yaml.*filter_alpa"):
        RetargetConfig.from_yaml(path)
    np.testing.assert_allclose(LeapRetargeter(cfg).scales, [1.4, 1.3, 1.35, 1.0])


def test_bad_arguments():
    rt = LeapRetargeter()
    with pytest.raises(ShapeError):
        rt.retarget(np.zeros((20, 3)))
    with pytest.raises(GshoiError, match="side"):
        rt.retarget(REST, side="both")


def test_other_robot_from_yaml(leap_yaml, tmp_path):
    """A robot file with two chains (thumb, index) works: joint order from the file."""
    two = {"name": "two", "units": "mm", "chains": {k: leap_yaml["chains"][k] for k in ("index", "thumb")}}
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump(two))
    rt = LeapRetargeter(RetargetConfig(robot=str(path)))
    q = rt.retarget(REST)
    assert q.shape == (8,) and rt.joint_names[:4] == ("index_mcp", "index_abd", "index_pip", "index_dip")
    assert np.abs(q[1:4]).max() < 0.15  # open hand → straight index
