"""GDP (paper Algorithms 1–3) and its batched variant, checked against analytic geometry.

Object Gaussians here are surfels sampled exactly on analytic surfaces (box, sphere, can),
so every "is the finger on the surface" check uses the shape's exact signed distance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gshoi.errors import GshoiError
from gshoi.gaussians.core import Gaussians
from gshoi.gdp import GDPConfig, depenetrate
from gshoi.gdp.cameras import BONE_KEYPOINTS, FINGER_JOINT_IDS, CameraSettings, bone_pene_depth

SPACING = 0.002


def _gauss(pts: np.ndarray, nrm: np.ndarray) -> Gaussians:
    f = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return Gaussians.from_points(f(pts), f(nrm), scales=0.8 * SPACING, opacities=0.9)


def box_surfels(lo, hi, seed=0) -> Gaussians:
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts, nrm = [], []
    for ax in range(3):
        o = [a for a in range(3) if a != ax]
        n = int(np.ceil(np.prod(hi[o] - lo[o]) / SPACING**2))
        for side, val in ((-1.0, lo[ax]), (1.0, hi[ax])):
            p = np.zeros((n, 3))
            for a in o:
                p[:, a] = rng.uniform(lo[a], hi[a], n)
            p[:, ax] = val
            q = np.zeros((n, 3))
            q[:, ax] = side
            pts.append(p)
            nrm.append(q)
    return _gauss(np.concatenate(pts), np.concatenate(nrm))


def box_sdf(p: np.ndarray, lo, hi) -> np.ndarray:
    c, h = (np.asarray(hi) + np.asarray(lo)) / 2, (np.asarray(hi) - np.asarray(lo)) / 2
    q = np.abs(p - c) - h
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def sphere_surfels(c, r) -> Gaussians:
    n = int(np.ceil(4 * np.pi * r**2 / SPACING**2))
    i = np.arange(n) + 0.5
    phi, th = np.arccos(1 - 2 * i / n), np.pi * (1 + 5**0.5) * i
    u = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], -1)
    return _gauss(np.asarray(c) + r * u, u)


def can_surfels(cx, cy, r, z0, z1, seed=0) -> Gaussians:
    """A cylinder along z (axis at x = cx, y = cy)."""
    rng = np.random.default_rng(seed)
    n = int(np.ceil(2 * np.pi * r * (z1 - z0) / SPACING**2))
    a = rng.uniform(0, 2 * np.pi, n)
    side_n = np.stack([np.cos(a), np.sin(a), np.zeros(n)], -1)
    side = np.stack([cx + r * np.cos(a), cy + r * np.sin(a), rng.uniform(z0, z1, n)], -1)
    m = int(np.ceil(np.pi * r**2 / SPACING**2))
    rr, b = r * np.sqrt(rng.uniform(0, 1, m)), rng.uniform(0, 2 * np.pi, m)
    disk = np.stack([cx + rr * np.cos(b), cy + rr * np.sin(b), np.zeros(m)], -1)
    caps = [disk + [0, 0, z0], disk + [0, 0, z1]]
    cap_n = [np.tile([0, 0, -1.0], (m, 1)), np.tile([0, 0, 1.0], (m, 1))]
    return _gauss(np.concatenate([side, *caps]), np.concatenate([side_n, *cap_n]))


def flexed_pose(hand, flex: dict[int, tuple[float, float, float]], F: int = 1) -> torch.Tensor:
    """A pose whose finger l (0 thumb … 4 pinky) has the given flexions; others flat."""
    eul = torch.zeros(15, 3)
    for l, zs in flex.items():
        for j, z in zip(FINGER_JOINT_IDS[l], zs, strict=True):
            eul[j - 1, 2] = z
    return hand.euler_to_pose(eul, torch.zeros(3))[None].repeat(F, 1, 1)


def bone_points(hand, pose, trans, finger: int, n: int = 25) -> np.ndarray:
    """[F, 3·n, 3] points along the finger's three bones (skeleton)."""
    kp = hand.forward(pose, trans).keypoints.double().numpy()
    t = np.linspace(0, 1, n)[:, None]
    segs = [kp[:, a][:, None] * (1 - t) + kp[:, b][:, None] * t for a, b in BONE_KEYPOINTS[finger]]
    return np.concatenate(segs, 1)


BOX = ((0.04, 0.03, -0.06), (0.22, 0.08, 0.06))  # in front of the palm (+y), fingers along +x


def test_bone_depth_matches_geometry(hand):
    """PeneDepth of a bone poking into the box's face: ≈ how deep its distal end is; 0 outside."""
    g = box_surfels(*BOX)
    kp = torch.zeros(3, 21, 3, dtype=torch.float64)
    a, b = BONE_KEYPOINTS[1][2]  # index tip bone
    for i, (y_prox, y_dist) in enumerate(((0.02, 0.035), (0.02, 0.028), (0.02, 0.0305))):
        kp[i, a] = torch.tensor([0.1, y_prox, 0.0])
        kp[i, b] = torch.tensor([0.1, y_dist, 0.0])
    d = bone_pene_depth(kp, torch.tensor([1, 1, 1]), (2,), g, CameraSettings())[:, 0]
    assert abs(float(d[0]) - 0.005) < 3e-4  # 5 mm inside: the face is seen 5 mm behind the camera
    assert float(d[1]) == 0.0  # 2 mm short of the face: nothing within the bone length
    assert 0.0 < float(d[2]) < 1e-3  # just inside


def test_finger_pushed_into_box_is_freed(hand):
    g = box_surfels(*BOX)
    pose, trans = flexed_pose(hand, {1: (0.9, 0.7, 0.4)}), torch.zeros(1, 3)
    before = box_sdf(bone_points(hand, pose, trans, 1), *BOX)
    assert before.min() < -0.01  # the index is deep in the box
    res = depenetrate(hand, pose, trans, g, method="paper")
    after = box_sdf(bone_points(hand, res.pose, trans, 1), *BOX)
    assert res.stats["fingers_fixed"] == 1 and res.stats["unfreed"] == []
    assert -1e-3 <= after.min() <= 1e-3, after.min()  # touching the face within 1 mm
    # Only the index finger's z angles changed; everything else is the input bit for bit.
    e0, e1 = hand.pose_to_euler(pose.double()), hand.pose_to_euler(res.pose.double())
    assert torch.allclose(e0[..., :2], e1[..., :2], atol=1e-6)
    keep = [j for j in range(16) if j not in FINGER_JOINT_IDS[1]]
    assert torch.equal(res.pose[:, keep], pose[:, keep])
    assert torch.equal(res.trans, trans)
    assert float(e1[0, FINGER_JOINT_IDS[1][0] - 1, 2]) > 0.1  # bent down onto the face, not left flat
    assert max(res.stats["final_pd_mm"][0]) <= GDPConfig().eps * 1e3


def test_no_penetration_returns_input_exactly(hand):
    g = box_surfels(*BOX)
    gen = torch.Generator().manual_seed(3)
    pose = flexed_pose(hand, {}, F=3) + 0.05 * torch.randn(3, 16, 3, generator=gen)
    trans = torch.tensor([[0.0, -0.05, 0.0]]).repeat(3, 1)  # hand 5 cm further from the box
    for method in ("fast", "paper"):
        res = depenetrate(hand, pose, trans, g, method=method)
        assert torch.equal(res.pose, pose)
        assert res.stats["fingers_penetrating"] == 0 and res.stats["renders"] == 3 * 15


def test_thumb_is_freed(hand):
    trans = torch.zeros(1, 3)
    bent = flexed_pose(hand, {0: (0.6, 0.8, 0.9)})
    tip = hand.forward(bent, trans).keypoints[0, 4].double().numpy()
    flat_pts = bone_points(hand, flexed_pose(hand, {}), trans, 0)[0]
    r = 0.6 * np.linalg.norm(flat_pts - tip, axis=-1).min()
    centre = tip + np.array([0.0, 0.6 * r, 0.0])  # the bent thumb's tip ends deep in the ball
    g = sphere_surfels(centre, r)
    sdf = lambda p: np.linalg.norm(p - centre, axis=-1) - r  # noqa: E731
    assert sdf(bone_points(hand, bent, trans, 0)).min() < -0.004
    for method in ("paper", "fast"):
        res = depenetrate(hand, bent, trans, g, method=method)
        assert res.stats["fingers_fixed"] == 1 and res.stats["unfreed"] == []
        after = sdf(bone_points(hand, res.pose, trans, 0))
        assert -1e-3 <= after.min() <= 1.5e-3, (method, after.min())
        e0, e1 = hand.pose_to_euler(bent.double()), hand.pose_to_euler(res.pose.double())
        assert torch.allclose(e0[..., :2], e1[..., :2], atol=1e-6)


def _random_case(hand, kind: str, seed: int, F: int = 3):
    gen = torch.Generator().manual_seed(seed)
    eul = torch.zeros(F, 15, 3)
    eul[..., 2] = 0.3 + 0.9 * torch.rand(F, 15, generator=gen)
    eul[..., 1] = 0.1 * (torch.rand(F, 15, generator=gen) - 0.5)
    glob = 0.1 * (torch.rand(F, 3, generator=gen) - 0.5)
    pose = hand.euler_to_pose(eul, glob)
    trans = 0.004 * (torch.rand(F, 3, generator=gen) - 0.5)
    if kind == "box":
        g = box_surfels((0.05, 0.025, -0.07), (0.2, 0.09, 0.07), seed=seed)
    elif kind == "sphere":
        g = sphere_surfels((0.12, 0.05, 0.0), 0.03)
    else:
        g = can_surfels(0.12, 0.05, 0.033, -0.06, 0.06, seed=seed)
    return pose, trans, g


@pytest.mark.parametrize("kind,seed", [("box", 1), ("sphere", 2), ("can", 3)])
def test_fast_agrees_with_paper(hand, kind, seed):
    pose, trans, g = _random_case(hand, kind, seed)
    paper = depenetrate(hand, pose, trans, g, method="paper")
    fast = depenetrate(hand, pose, trans, g, method="fast")
    assert paper.stats["fingers_penetrating"] >= 3  # the case exercises GDP
    assert paper.stats["fingers_fixed"] == fast.stats["fingers_fixed"]
    assert paper.stats["unfreed"] == fast.stats["unfreed"]
    ea, eb = hand.pose_to_euler(paper.pose.double()), hand.pose_to_euler(fast.pose.double())
    assert float((ea - eb).abs().max()) <= math.radians(2.0)
    pd = np.abs(np.array(paper.stats["final_pd_mm"]) - np.array(fast.stats["final_pd_mm"]))
    assert pd.max() <= 0.2
    assert fast.stats["render_calls"] < paper.stats["render_calls"]


def test_finger_inside_is_reported(hand):
    """Index phalanges inside a box that also blocks the flat finger: unfreed, no crash."""
    lo, hi = (0.08, -0.03, 0.016), (0.25, 0.06, 0.06)
    g = box_surfels(lo, hi)
    pose, trans = flexed_pose(hand, {1: (0.3, 0.3, 0.2)}), torch.zeros(1, 3)
    assert box_sdf(bone_points(hand, pose, trans, 1), lo, hi).min() < -0.005
    for method in ("paper", "fast"):
        res = depenetrate(hand, pose, trans, g, method=method)
        assert res.stats["unfreed"] == [(0, 1)], res.stats["unfreed"]
        assert res.stats["fingers_fixed"] == 0
        assert torch.isfinite(res.pose).all()
        flat = flexed_pose(hand, {})
        j = list(FINGER_JOINT_IDS[1])
        kept = torch.equal(res.pose[:, j], pose[:, j])
        flattened = torch.allclose(res.pose[:, j], flat[:, j], atol=1e-6)
        assert kept or flattened
        assert res.stats["final_pd_mm"][0][1] <= res.stats["initial_pd_mm"][0][1] + 1e-9


def _ball_at_index_tip(hand, flex, inside=0.004, radius=0.008):
    """Index flexed to ``flex`` with its tip ``inside`` m deep in a small ball on the tip bone's axis."""
    pose, trans = flexed_pose(hand, {1: flex}), torch.zeros(1, 3)
    kp = hand.forward(pose, trans).keypoints[0].double().numpy()
    a, b = BONE_KEYPOINTS[1][2]
    axis = (kp[b] - kp[a]) / np.linalg.norm(kp[b] - kp[a])
    centre = kp[b] + axis * (radius - inside)
    sdf = lambda p: np.linalg.norm(p - centre, axis=-1) - radius  # noqa: E731
    return pose, trans, sphere_surfels(centre, radius), sdf


def test_cap_input_stops_at_input_angle(hand):
    """Only the tip bone penetrates: with cap="input" the root and middle joints return to their
    input angles (not beyond), the tip joint stops at the surface, and the pose error is small;
    with cap="limit" (the paper's literal rule) the straight finger's root keeps rising until the
    finger hits the ball, past its input angle."""
    flex = (0.3, 0.3, 0.5)
    pose, trans, g, sdf = _ball_at_index_tip(hand, flex)
    pts = bone_points(hand, pose, trans, 1)[0].reshape(3, -1, 3)
    assert sdf(pts[0]).min() > 0.01 and sdf(pts[1]).min() > 0.01 and sdf(pts[2]).min() < -0.003
    dz = GDPConfig().delta_z
    kp0 = hand.forward(pose, trans).keypoints[0].double().numpy()
    joints = FINGER_JOINT_IDS[1] - 1
    limits = hand.limits[joints, 2, 1].double().numpy()
    err = {}
    for cap in ("input", "limit"):
        res = {
            m: depenetrate(hand, pose, trans, g, method=m, config=GDPConfig(cap=cap))
            for m in ("paper", "fast")
        }
        assert res["paper"].stats["steps"] == res["fast"].stats["steps"]
        assert torch.equal(res["paper"].pose, res["fast"].pose)
        out = res["fast"]
        z = hand.pose_to_euler(out.pose.double())[0, joints, 2].numpy()
        after = sdf(bone_points(hand, out.pose, trans, 1)[0])
        assert out.stats["fingers_fixed"] == 1 and -1e-3 <= after.min() <= 2e-3, (
            cap,
            after.min(),
        )  # docs: 1–2 mm
        kp = hand.forward(out.pose, trans).keypoints[0].double().numpy()
        err[cap] = np.linalg.norm(kp - kp0, axis=-1).mean()
        if cap == "input":
            assert (
                flex[0] - dz - 1e-6 <= z[0] <= flex[0] + 1e-6
                and flex[1] - dz - 1e-6 <= z[1] <= flex[1] + 1e-6
            )
            assert 0.0 <= z[2] < flex[2]  # the tip joint stopped at the ball, short of its input
            assert (z < limits - 0.1).all()
        else:
            assert flex[0] + 5 * dz < z[0] < limits[0]  # the straight finger rose past the input
    assert err["input"] < 0.5 * err["limit"], err


def test_cap_steps(hand):
    """The walk's step budget: floor(max(input z, 0) / δz), never past the joint limit."""
    from gshoi.gdp.problem import prepare as _prepare

    pose = flexed_pose(hand, {1: (-0.2, 0.255, 1.6)})  # hyperextended, flexed, past the limit (1.396)
    dz = 0.01
    for cap in ("input", "limit"):
        prob = _prepare(hand, pose, torch.zeros(1, 3), None, None, GDPConfig(delta_z=dz, cap=cap))
        assert prob.chain is not None  # OpenHand's fingers are simple chains
        lim = np.floor(hand.limits[FINGER_JOINT_IDS[1] - 1, 2, 1].double().numpy() / dz + 1e-9)
        want = [0, 25, lim[2]] if cap == "input" else lim
        assert prob.steps[0, 1].tolist() == [int(x) for x in want], (cap, prob.steps[0, 1])
        assert (prob.steps[0, 2] == 0).all() == (cap == "input")  # the flat middle finger: no budget


def test_finger_chain_matches_forward(hand):
    """The per-finger chain used for candidates equals full forward kinematics, whatever the batch."""
    from gshoi.gdp.problem import prepare as _prepare

    gen = torch.Generator().manual_seed(5)
    F = 3
    pose = 0.4 * torch.randn(F, 16, 3, generator=gen)
    trans = 0.02 * torch.randn(F, 3, generator=gen)
    shape = 0.05 * torch.randn(F, 21, generator=gen)
    prob = _prepare(hand, pose, trans, shape, None, GDPConfig(cap="limit"))
    rng = np.random.default_rng(0)
    M = 30
    fr, fi = rng.integers(0, F, M), rng.integers(0, 5, M)
    ks = np.minimum(rng.integers(0, 200, (M, 3)), prob.steps[fr, fi])
    fast = prob.finger_keypoints(fr, fi, ks)
    one = torch.cat([prob.finger_keypoints(fr[i : i + 1], fi[i : i + 1], ks[i : i + 1]) for i in range(M)])
    assert torch.equal(fast, one)  # bit-identical however the candidates are batched
    prob.chain = None  # the reference: compose the pose, full hand forward kinematics
    ref = prob.finger_keypoints(fr, fi, ks)
    assert float((fast - ref).abs().max()) < 1e-12


def test_bad_inputs(hand):
    g = sphere_surfels((0.12, 0.05, 0.0), 0.03)
    pose = torch.zeros(2, 16, 3)
    bad = pose.clone()
    bad[1, 3, 0] = float("nan")
    with pytest.raises(GshoiError, match="NaN"):
        depenetrate(hand, bad, torch.zeros(2, 3), g)
    with pytest.raises(GshoiError, match="trans"):
        depenetrate(hand, pose, torch.zeros(3, 3), g)
    with pytest.raises(GshoiError, match="method"):
        depenetrate(hand, pose, torch.zeros(2, 3), g, method="slow")
    with pytest.raises(GshoiError, match="delta_z"):
        GDPConfig(delta_z=0.0)
    with pytest.raises(GshoiError, match="size"):
        GDPConfig(size=0)
    with pytest.raises(GshoiError, match="cap"):
        GDPConfig(cap="none")
