"""The Gaussians container: shapes, validation, views, SH, concatenation."""

from __future__ import annotations

import math

import pytest
import torch

from gshoi import geometry as geo
from gshoi.errors import GshoiError, ShapeError
from gshoi.gaussians import SH_C0, Gaussians, eval_sh, quats_from_normals, rgb_to_sh


def _random(n: int, deg: int = 0, seed: int = 0, batch: tuple[int, ...] = ()) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(*batch, n, 4, generator=g)
    return Gaussians(
        torch.randn(*batch, n, 3, generator=g),
        q / q.norm(dim=-1, keepdim=True),
        torch.rand(*batch, n, 2, generator=g) * 0.01 + 1e-4,
        torch.rand(*batch, n, generator=g) * 0.98 + 0.01,
        torch.randn(*batch, n, (deg + 1) ** 2, 3, generator=g),
    )


def test_shapes_are_checked():
    g = _random(5)
    with pytest.raises(ShapeError, match="quats"):
        Gaussians(g.means, g.quats[:, :3], g.scales, g.opacities, g.sh)
    with pytest.raises(ShapeError, match="scales"):
        Gaussians(g.means, g.quats, g.scales[:4], g.opacities, g.sh)
    with pytest.raises(ShapeError, match="opacities"):
        Gaussians(g.means, g.quats, g.scales, g.opacities[:, None], g.sh)
    with pytest.raises(ShapeError, match=r"\(deg\+1\)"):
        Gaussians(g.means, g.quats, g.scales, g.opacities, torch.zeros(5, 3, 3))
    with pytest.raises(ShapeError, match="means"):
        Gaussians(g.means[:, :2], g.quats, g.scales, g.opacities, g.sh)
    with pytest.raises(ShapeError, match="floating"):
        Gaussians(g.means.long(), g.quats, g.scales, g.opacities, g.sh)


def test_validate_refuses_bad_values_and_names_the_field():
    g = _random(6)
    assert g.validate() is g
    bad = g.clone()
    bad.means[3, 1] = float("nan")
    with pytest.raises(GshoiError, match=r"means has 1 NaN/Inf.*index \[3, 1\]"):
        bad.validate()
    bad = g.clone()
    bad.scales[2, 0] = 0.0
    with pytest.raises(GshoiError, match="scales must be > 0"):
        bad.validate()
    for o in (0.0, 1.0, 1.5):
        bad = g.clone()
        bad.opacities[1] = o
        with pytest.raises(GshoiError, match="opacities"):
            bad.validate()
    bad = g.clone()
    bad.quats[4] *= 1.5
    with pytest.raises(GshoiError, match=r"not unit.*normalized"):
        bad.validate()
    fixed = bad.normalized().validate()
    assert torch.allclose(fixed.quats[4], g.quats[4], atol=1e-6)
    zero = g.clone()
    zero.quats[0] = 0.0
    with pytest.raises(GshoiError, match="zero quaternion"):
        zero.normalized()


def test_normals_are_rotation_column_two():
    g = _random(200, seed=1)
    R = geo.quaternion_to_matrix(g.quats)
    assert torch.allclose(g.normals, R[..., 2], atol=1e-6)
    assert torch.allclose(g.rotations, R)
    assert torch.allclose(g.normals.norm(dim=-1), torch.ones(200), atol=1e-6)


def test_colors_are_the_dc_formula():
    g = _random(50, deg=2, seed=2)
    expect = (0.5 + 0.28209479177387814 * g.sh[:, 0]).clamp(0, 1)
    assert torch.equal(g.colors, expect)
    assert g.sh_degree == 2 and g.num == 50 and len(g) == 50
    rgb = torch.rand(10, 3, generator=torch.Generator().manual_seed(0))
    assert torch.allclose((0.5 + SH_C0 * rgb_to_sh(rgb)), rgb, atol=1e-6)


def test_quats_from_normals_builds_proper_frames():
    n = torch.randn(300, 3, generator=torch.Generator().manual_seed(3))
    n = torch.cat([n, torch.eye(3), -torch.eye(3)])  # axis-aligned edge cases
    q = quats_from_normals(n)
    R = geo.quaternion_to_matrix(q)
    assert torch.allclose(R[..., 2], n / n.norm(dim=-1, keepdim=True), atol=1e-5)
    assert torch.allclose(R.transpose(-1, -2) @ R, torch.eye(3).expand_as(R), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(len(n)), atol=1e-5)
    # With a tangent: column 0 is its projection on the plane.
    t = torch.tensor([[1.0, 0.0, 1.0]])
    R = geo.quaternion_to_matrix(quats_from_normals(torch.tensor([[0.0, 0.0, 2.0]]), t))[0]
    assert torch.allclose(R[:, 0], torch.tensor([1.0, 0.0, 0.0]), atol=1e-6)
    assert torch.allclose(R[:, 1], torch.tensor([0.0, 1.0, 0.0]), atol=1e-6)


def test_from_points():
    means = torch.randn(40, 3, generator=torch.Generator().manual_seed(4))
    normals = torch.randn(40, 3, generator=torch.Generator().manual_seed(5))
    g = Gaussians.from_points(means, normals, scales=2e-3, colors=(0.2, 0.4, 0.6), opacities=0.7, sh_degree=1)
    g.validate()
    assert torch.equal(g.means, means)
    assert torch.allclose(g.normals, normals / normals.norm(dim=-1, keepdim=True), atol=1e-5)
    assert torch.allclose(g.colors, torch.tensor([0.2, 0.4, 0.6]).expand(40, 3), atol=1e-6)
    assert torch.equal(g.scales, torch.full((40, 2), 2e-3))
    assert torch.allclose(g.opacities, torch.full((40,), 0.7))
    assert g.sh_degree == 1 and bool((g.sh[:, 1:] == 0).all())
    up = Gaussians.from_points(means)
    assert torch.allclose(up.normals, torch.tensor([0.0, 0.0, 1.0]).expand(40, 3), atol=1e-6)


def test_subset_by_index_mask_and_slice():
    g = _random(10, deg=1)
    idx = torch.tensor([7, 2, 2])
    s = g.subset(idx)
    assert s.num == 3 and torch.equal(s.means, g.means[idx]) and torch.equal(s.sh, g.sh[idx])
    mask = g.opacities > 0.5
    m = g.subset(mask)
    assert m.num == int(mask.sum()) and torch.equal(m.quats, g.quats[mask])
    assert torch.equal(g.subset(slice(2, 5)).scales, g.scales[2:5])
    with pytest.raises(ShapeError):
        g.subset(torch.ones(3, dtype=torch.bool))
    with pytest.raises(ShapeError, match="range"):
        g.subset([10])
    b = _random(10, batch=(2,))
    bs = b.subset(idx)
    assert bs.batch_shape == (2,) and torch.equal(bs.means, b.means[:, idx])


def test_cat_pads_sh_and_broadcasts_batches():
    a, b = _random(4, deg=0, seed=1), _random(6, deg=2, seed=2)
    c = Gaussians.cat([a, b])
    assert c.num == 10 and c.sh_degree == 2
    assert torch.equal(c.sh[:4, 0], a.sh[:, 0]) and bool((c.sh[:4, 1:] == 0).all())
    assert torch.equal(c.sh[4:], b.sh) and torch.equal(c.means[4:], b.means)
    # An unbatched object joins each frame of a batched hand.
    hand = _random(5, batch=(3,), seed=3)
    scene = Gaussians.cat([a, hand])
    assert scene.batch_shape == (3,) and scene.num == 9
    for f in range(3):
        assert torch.equal(scene[f].means[:4], a.means) and torch.equal(scene[f].means[4:], hand[f].means)
    assert [x.num for x in scene.unbind()] == [9, 9, 9]
    with pytest.raises(ShapeError):
        Gaussians.cat([_random(2, batch=(2,)), _random(2, batch=(3,))])
    with pytest.raises(GshoiError):
        Gaussians.cat([])
    with pytest.raises(ShapeError, match="subset"):
        a[0]


def test_device_and_dtype_moves():
    g = _random(8, deg=1)
    d = g.to(dtype=torch.float64)
    assert d.means.dtype == torch.float64 and d.sh.dtype == torch.float64
    assert torch.allclose(d.means.float(), g.means)
    assert g.to("cpu").device.type == "cpu"
    if torch.cuda.is_available():  # pragma: no cover - only with a GPU
        cu = g.to("cuda")
        assert cu.device.type == "cuda" and torch.equal(cu.to("cpu").means, g.means)
    with pytest.raises(ShapeError, match="is on meta"):
        Gaussians(g.means, g.quats, g.scales, g.opacities, g.sh.to("meta"))


def _fibonacci_sphere(n: int) -> torch.Tensor:
    i = torch.arange(n, dtype=torch.float64) + 0.5
    phi = torch.acos(1 - 2 * i / n)
    theta = math.pi * (1 + 5**0.5) * i
    return torch.stack(
        [torch.cos(theta) * torch.sin(phi), torch.sin(theta) * torch.sin(phi), torch.cos(phi)], -1
    )


def test_eval_sh_basis_is_orthonormal():
    """Recover each of the 16 basis functions through eval_sh and integrate their products."""
    d = _fibonacci_sphere(4000)
    c = 0.2  # keeps 0.5 + c·Y inside [0, 1], so the clamp is inactive
    Y = []
    for k in range(16):
        sh = torch.zeros(len(d), 16, 3, dtype=torch.float64)
        sh[:, k, 0] = c
        Y.append((eval_sh(sh, d)[:, 0] - 0.5) / c)
    Y = torch.stack(Y, 1)  # [P, 16]
    gram = 4 * math.pi * Y.T @ Y / len(d)
    assert torch.allclose(gram, torch.eye(16, dtype=torch.float64), atol=1e-3)
    # Band 1 in the 3DGS sign convention: Y_1 = −C1·y, Y_2 = C1·z, Y_3 = −C1·x.
    C1 = math.sqrt(3 / (4 * math.pi))
    assert torch.allclose(Y[:, 1:4], C1 * torch.stack([-d[:, 1], d[:, 2], -d[:, 0]], 1), atol=1e-9)


def test_colors_from_view_uses_all_bands():
    g = _random(30, deg=0, seed=6)
    assert torch.equal(g.colors_from(torch.zeros(3)), g.colors)
    h = g.with_sh_degree(1)
    h.sh[:, 2, :] = 0.5  # the z band: brighter seen from below (view dir +z)
    lo = h.colors_from(torch.tensor([0.0, 0.0, -100.0]))
    hi = h.colors_from(torch.tensor([0.0, 0.0, 100.0]))
    expect = (h.sh[:, 0] * SH_C0 + 0.5 + 0.5 * 0.4886025119029199).clamp(0, 1)
    assert torch.allclose(lo, expect, atol=1e-3)
    assert bool((lo >= hi).all()) and bool((lo > hi).any())
