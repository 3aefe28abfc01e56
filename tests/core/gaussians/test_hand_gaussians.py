"""Hand Gaussians: sampling, colours, skinning, posing, regression, left hand, shapes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from helpers import random_euler
from scipy.spatial import cKDTree

from gshoi import geometry as geo
from gshoi.errors import GshoiError, ShapeError
from gshoi.gaussians import Gaussians
from gshoi.gaussians.hand import HandGaussians, skin_weights_at, vertex_normals
from gshoi.hand import OpenHand

N = 6000


@pytest.fixture(scope="module")
def hg(hand) -> HandGaussians:
    return HandGaussians(hand, num=N, seed=0)


def random_poses(hand, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Uniform in-limit finger poses, random global orientations and translations."""
    g = torch.Generator().manual_seed(seed)
    euler = random_euler(hand, n, g)
    go = geo.matrix_to_axis_angle(geo.quaternion_to_matrix(torch.randn(n, 4, generator=g)))
    return hand.euler_to_pose(euler, go), 0.1 * torch.randn(n, 3, generator=g)


def _distance_to_mesh(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(
        np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(verts, dtype=np.float64), faces
    )
    return np.sqrt(d2)


def _mesh_normals_at(hg: HandGaussians, verts: torch.Tensor) -> torch.Tensor:
    """The posed mesh's (interpolated vertex) normal under each surfel: [N, 3]."""
    faces = torch.as_tensor(hg.hand.faces)
    vn = vertex_normals(verts, faces)[faces[hg.face_ids]]
    n = (vn * hg.bary[:, :, None]).sum(1)
    return n / n.norm(dim=-1, keepdim=True)


def _face_areas(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    t = v[f]
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


# -- construction ---------------------------------------------------------------------------
def test_count_colours_and_scales(hg, hand):
    assert hg.num == N and len(hg) == N
    c = hg.colors
    assert c.shape == (N, 3) and bool((c >= 0).all()) and bool((c <= 1).all())
    mean = c.mean(0)
    assert mean[0] > mean[1] > mean[2] > 0.4 and 0.75 < float(mean[0]) < 0.95  # skin: R > G > B
    lum = c.mean(1)
    assert 0.01 < float(lum.std()) < 0.1  # varied, but not noise
    # Smooth variation: neighbours differ far less than random pairs.
    p = hg.canonical().means.numpy()
    _, nn = cKDTree(p).query(p, k=2)
    near = (c - c[nn[:, 1]]).norm(dim=-1).mean()
    rand = (c - c[torch.randperm(N, generator=torch.Generator().manual_seed(0))]).norm(dim=-1).mean()
    assert float(near) < 0.5 * float(rand)
    # Scales follow the sampling density: ≈ 0.65 · sqrt(area / N), slightly anisotropic.
    area = _face_areas(hand.rest_vertices().double().numpy(), hand.faces).sum()
    s = hg.canonical().scales
    geo_mean = s.prod(-1).sqrt()
    assert torch.allclose(geo_mean, torch.full((N,), 0.65 * math.sqrt(area / N)), rtol=1e-4)
    ratio = s[:, 0] / s[:, 1]
    assert float(ratio.min()) >= 1.0 - 1e-6 and float(ratio.max()) <= 1.3 + 1e-6 and float(ratio.std()) > 0.02
    sh = hg.canonical().sh
    assert sh.shape == (N, 1, 3)


def test_samples_are_area_uniform_and_seeded(hg, hand):
    V = hand.rest_vertices().double().numpy()
    area = _face_areas(V, hand.faces)
    # Fraction of surfels in each anatomical part ≈ fraction of the area there.
    face_part = np.array([np.bincount(hand.parts[f], minlength=17).argmax() for f in hand.faces])
    part_area = np.bincount(face_part, weights=area, minlength=17) / area.sum()
    got = np.bincount(face_part[hg.face_ids.numpy()], minlength=17) / N
    assert np.abs(got - part_area).max() < 0.01
    assert np.allclose(hg.bary.sum(1).numpy(), 1.0, atol=1e-6) and bool((hg.bary >= 0).all())
    # Even spacing: no two surfels much closer than the sample spacing.
    p = hg.canonical().means.numpy()
    d, _ = cKDTree(p).query(p, k=2)
    assert np.percentile(d[:, 1], 1) > 0.5 * hg.spacing
    again = HandGaussians(hand, num=500, seed=3)
    same = HandGaussians(hand, num=500, seed=3)
    other = HandGaussians(hand, num=500, seed=4)
    assert torch.equal(again.canonical().means, same.canonical().means)
    assert torch.equal(again.colors, same.colors)
    assert not torch.equal(again.canonical().means, other.canonical().means)


def test_weights_and_parts(hg, hand):
    W = hand.skin_weights.double().numpy()
    F = hand.faces[hg.face_ids.numpy()]
    expect = (W[F] * hg.bary.double().numpy()[:, :, None]).sum(1)
    assert np.allclose(hg.weights.double().numpy(), expect, atol=1e-6)
    assert np.allclose(hg.weights.sum(1).numpy(), 1.0, atol=1e-5)
    # The weight volume by closest-point lookup agrees on the surface and just off it.
    can = hg.canonical()
    on = skin_weights_at(hand, can.means.numpy())
    assert np.abs(on - expect).max() < 1e-3
    off = skin_weights_at(hand, (can.means + 1e-4 * can.normals).numpy())
    assert np.abs(off - expect).mean() < 1e-3
    # Parts come from the nearest skin vertex.
    _, nn = cKDTree(hand.rest_vertices().numpy()).query(can.means.numpy())
    assert np.array_equal(hg.parts, hand.parts[nn])
    assert set(np.unique(hg.parts)) == set(range(17))


def test_rest_pose_is_the_canonical_set(hg):
    can = hg.canonical()
    rest = hg.posed(torch.zeros(16, 3))
    assert isinstance(rest, Gaussians) and rest.batch_shape == ()
    assert torch.allclose(rest.means, can.means, atol=1e-6)
    assert torch.allclose(rest.normals, can.normals, atol=1e-5)
    rest.validate()
    # Canonical normals are the skin's interpolated vertex normals.
    assert torch.allclose(can.normals, _mesh_normals_at(hg, hg.hand.rest_vertices()), atol=1e-5)


def test_rigid_motion_is_exact(hg):
    """Global orientation and translation alone move every surfel rigidly."""
    aa = torch.tensor([0.3, -1.1, 0.7])
    t = torch.tensor([0.05, -0.02, 0.3])
    pose = torch.zeros(16, 3)
    pose[0] = aa
    g = hg.posed(pose, t)
    can = hg.canonical()
    R = geo.axis_angle_to_matrix(aa)
    wrist = hg.hand.rest_keypoints()[0]
    expect = (can.means - wrist) @ R.T + wrist + t
    assert torch.allclose(g.means, expect, atol=1e-6)
    assert torch.allclose(g.rotations, R @ can.rotations, atol=1e-5)
    assert torch.allclose(g.scales, can.scales)


# -- posing against the mesh ------------------------------------------------------------------
def test_posed_centres_lie_on_the_posed_skin(hg, hand):
    pose, trans = random_poses(hand, 5, seed=11)
    g = hg.posed(pose, trans)
    assert g.batch_shape == (5,) and g.num == N
    verts = hand.forward(pose, trans, with_vertices=True).vertices
    for b in range(5):
        d = _distance_to_mesh(g.means[b].numpy(), verts[b].numpy(), hand.faces)
        assert d.max() < 0.5e-3, f"pose {b}: max distance {d.max() * 1e3:.3f} mm"


def test_offsets_move_surfels_off_the_skin(hand):
    off = HandGaussians(hand, num=1000, seed=1, offset_std=0.5e-3)
    assert float(off.offsets.abs().max()) <= 1e-3 + 1e-9 and float(off.offsets.std()) > 1e-4
    pose, trans = random_poses(hand, 2, seed=12)
    g = off.posed(pose, trans)
    verts = hand.forward(pose, trans, with_vertices=True).vertices
    for b in range(2):
        d = _distance_to_mesh(g.means[b].numpy(), verts[b].numpy(), hand.faces)
        assert (d < 0.5e-3 + off.offsets.abs().numpy()).all()
        assert d.mean() > 1e-4  # really off the surface


def test_regressed_keypoints_match_fk(hg, hand):
    pose, trans = random_poses(hand, 8, seed=21)
    g = hg.posed(pose, trans)
    kp = hg.keypoints(g)
    assert kp.shape == (8, 21, 3)
    fk = hand.forward(pose, trans).keypoints
    err = (kp - fk).norm(dim=-1)
    assert float(err.mean()) < 3e-3, f"mean {float(err.mean()) * 1e3:.2f} mm"
    assert torch.allclose(hg.keypoints(g.means), kp)
    assert hg.regressor.shape == (21, N)
    assert torch.allclose(hg.regressor.sum(1), torch.ones(21), atol=1e-5)
    with pytest.raises(ShapeError):
        hg.keypoints(torch.zeros(5, 3))


def test_posed_normals_agree_with_the_posed_mesh(hg, hand):
    pose, trans = random_poses(hand, 6, seed=31)
    g = hg.posed(pose, trans)
    verts = hand.forward(pose, trans, with_vertices=True).vertices
    cos = torch.stack([(g.normals[b] * _mesh_normals_at(hg, verts[b])).sum(-1) for b in range(6)])
    # Uniform in-limit poses include extreme flexion, where the LBS mesh folds in creases.
    assert float(cos.mean()) > 0.95 and float(cos.median()) > 0.99
    assert bool((cos.mean(1) > 0.93).all())
    R = g.rotations
    assert torch.allclose(R.transpose(-1, -2) @ R, torch.eye(3).expand_as(R), atol=1e-4)


def test_batched_equals_single_and_is_differentiable(hg, hand):
    pose, trans = random_poses(hand, 3, seed=41)
    gb = hg.posed(pose, trans)
    for b in range(3):
        gs = hg.posed(pose[b], trans[b])
        assert torch.allclose(gb[b].means, gs.means, atol=1e-6)
        assert torch.allclose(gb[b].quats, gs.quats, atol=1e-6)
    p = pose.clone().requires_grad_(True)
    t = trans.clone().requires_grad_(True)
    s = torch.zeros(21, requires_grad=True)
    loss = hg.keypoints(hg.posed(p, t, s)).square().sum() + hg.posed(p, t, s).quats[..., 1].sum()
    loss.backward()
    for x in (p, t, s):
        assert x.grad is not None and bool(torch.isfinite(x.grad).all()) and float(x.grad.abs().sum()) > 0
    with pytest.raises(ShapeError):
        hg.posed(torch.zeros(15, 3))


def test_surfels_follow_shape_changes(hg, hand):
    g = torch.Generator().manual_seed(5)
    shape = torch.zeros(2, 21)
    shape[:, 0] = torch.tensor([0.1, -0.1])  # global scale ±10%
    shape[:, 1:] = 0.1 * torch.randn(2, 20, generator=g)  # bone lengths
    pose, trans = random_poses(hand, 2, seed=51)
    gp = hg.posed(pose, trans, shape)
    verts = hand.forward(pose, trans, shape, with_vertices=True).vertices
    for b in range(2):
        d = _distance_to_mesh(gp.means[b].numpy(), verts[b].numpy(), hand.faces)
        assert d.max() < 0.5e-3
    # A 10% larger hand has ≈ 10% larger surfels.
    big = hg.canonical(torch.tensor([0.1] + [0.0] * 20))
    ratio = big.scales / hg.canonical().scales
    assert torch.allclose(ratio, torch.full_like(ratio, math.exp(0.1)), rtol=1e-3)
    one = hg.posed(pose[0], trans[0], shape[0])
    assert torch.allclose(one.means, gp[0].means, atol=1e-6)


def test_left_hand(hg):
    left = OpenHand(side="left")
    lg = HandGaussians(left, num=N // 2, seed=0)
    # The left set covers the mirror image of the right one, as densely, in the same tones.
    mirror = torch.tensor([1.0, 1.0, -1.0])
    d, nn = cKDTree((hg.canonical().means * mirror).numpy()).query(lg.canonical().means.numpy())
    assert d.mean() < 0.6 * hg.spacing and d.max() < 2.5 * hg.spacing
    assert float((lg.colors - hg.colors[nn]).abs().mean()) < 0.03
    pose, trans = random_poses(left, 3, seed=61)
    g = lg.posed(pose, trans)
    out = left.forward(pose, trans, with_vertices=True)
    err = (lg.keypoints(g) - out.keypoints).norm(dim=-1)
    assert float(err.mean()) < 3e-3
    for b in range(3):
        d = _distance_to_mesh(g.means[b].numpy(), out.vertices[b].numpy(), left.faces)
        assert d.max() < 0.5e-3
        cos = (g.normals[b] * _mesh_normals_at(lg, out.vertices[b])).sum(-1)
        assert float(cos.mean()) > 0.93


def test_bad_arguments(hand):
    with pytest.raises(GshoiError, match="at least 100"):
        HandGaussians(hand, num=10)
    with pytest.raises(GshoiError, match="opacity"):
        HandGaussians(hand, num=200, opacity=1.0)

    class NoSkin:
        side = "right"

    with pytest.raises(GshoiError, match="rest_vertices"):
        HandGaussians(NoSkin(), num=200)
