"""Tests for the reference 2DGS rasteriser against analytic geometry, hand-computed
compositing and an independent brute-force per-pixel loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gshoi.errors import GshoiError
from gshoi.geometry import matrix_to_quaternion
from gshoi.render.camera import Cameras
from gshoi.render.reference import rasterize, rasterize_gaussians

F64 = torch.float64
FIELDS = ("rgb", "alpha", "depth_expected", "depth_median", "normals", "distortion")


# ---------------------------------------------------------------- helpers
def _frames_from_normals(n: torch.Tensor) -> torch.Tensor:
    """Unit quaternions whose rotation has column 2 = n (tangents arbitrary): n [N,3] → [N,4]."""
    ref = torch.where(
        n[:, :1].abs() < 0.9, torch.tensor([1.0, 0, 0], dtype=n.dtype), torch.tensor([0, 1.0, 0])
    )
    tu = torch.nn.functional.normalize(torch.cross(ref.to(n.dtype), n, dim=-1), dim=-1)
    tv = torch.cross(n, tu, dim=-1)
    return matrix_to_quaternion(torch.stack([tu, tv, n], dim=-1))


def _facing_camera(N: int, dtype=F64) -> torch.Tensor:
    return torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=dtype).expand(N, 4).clone()


def _axis_camera(W: int, H: int, f: float, near: float = 0.01, far: float = 10.0) -> Cameras:
    """Camera at the origin looking down world +z (identity extrinsic), principal point at the centre."""
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=F64)
    return Cameras(torch.eye(4, dtype=F64), K, W, H, near, far)


def _one_pixel(near: float = 0.01, far: float = 10.0) -> Cameras:
    """A 1×1 image whose only ray is the camera axis (0, 0, 1)."""
    return _axis_camera(1, 1, 100.0, near, far)


def _render1(z, opac, colors=None, cams=None, **kw):
    """Surfels facing the camera on its axis at depths z; returns the 1×1 render."""
    z = torch.as_tensor(z, dtype=F64)
    N = len(z)
    means = torch.stack([torch.zeros(N, dtype=F64), torch.zeros(N, dtype=F64), z], -1)
    colors = torch.eye(N, 3, dtype=F64) if colors is None else colors
    scales = torch.full((N, 2), 0.01, dtype=F64)
    return rasterize(
        means, _facing_camera(N), scales, torch.as_tensor(opac, dtype=F64), colors, cams or _one_pixel(), **kw
    )


def _brute_force(means, quats, scales, opac, colors, cams: Cameras, bg):
    """Independent per-pixel loop (numpy, float64, scipy rotations, a 3×3 solve per hit)."""
    m, s, o, col = (np.asarray(x, dtype=np.float64) for x in (means, scales, opac, colors))
    q = np.asarray(quats, dtype=np.float64)
    rot = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy wants (x, y, z, w)
    C, H, W, D = len(cams), cams.height, cams.width, col.shape[1]
    out = {k: np.zeros((C, H, W) + e) for k, e in zip(FIELDS, [(D,), (), (), (), (3,), ()], strict=True)}
    for c in range(C):
        V = cams.viewmats[c].numpy()
        K = cams.Ks[c].numpy()
        near, far = float(cams.near[c]), float(cams.far[c])
        pc = m @ V[:3, :3].T + V[:3, 3]
        rc = np.einsum("ij,njk->nik", V[:3, :3], rot)
        order = np.argsort(pc[:, 2], kind="stable")
        for j in range(H):
            for i in range(W):
                d = np.linalg.solve(K, [i + 0.5, j + 0.5, 1.0])
                T, rgb, acc, zs, nsum, med = 1.0, np.zeros(D), 0.0, 0.0, np.zeros(3), 0.0
                layers = []  # (w, z) of every composited surfel
                for k in order:
                    if pc[k, 2] <= near:
                        continue
                    tu, tv, n = rc[k][:, 0], rc[k][:, 1], rc[k][:, 2]
                    if abs(n @ d) < 1e-8 * np.linalg.norm(d):
                        rho3, lam = math.inf, math.nan
                    else:
                        A = np.stack([s[k, 0] * tu, s[k, 1] * tv, -d], axis=1)
                        u, v, lam = np.linalg.solve(A, -pc[k])
                        rho3 = u * u + v * v
                    proj = (K @ pc[k])[:2] / pc[k, 2]
                    rho2 = 2.0 * float(np.sum((np.array([i + 0.5, j + 0.5]) - proj) ** 2))
                    rho, z = (rho3, lam) if rho3 <= rho2 else (rho2, pc[k, 2])
                    a = min(0.99, o[k] * math.exp(-0.5 * rho))
                    if a < 1 / 255 or z < near or z > far:
                        continue
                    w = a * T
                    layers.append((w, z))
                    rgb += w * col[k]
                    acc += w
                    zs += w * z
                    nf = n if n @ pc[k] <= 0 else -n
                    nsum += w * (V[:3, :3].T @ nf)
                    if T * (1 - a) < 0.5 and T >= 0.5:
                        med = z
                    T *= 1 - a
                    if T < 1e-4:
                        break
                out["rgb"][c, j, i] = rgb + T * np.asarray(bg)
                out["alpha"][c, j, i] = acc
                out["depth_expected"][c, j, i] = zs / acc if acc > 0 else 0.0
                out["depth_median"][c, j, i] = med
                out["normals"][c, j, i] = nsum
                out["distortion"][c, j, i] = sum(
                    wa * wb * (za - zb) ** 2
                    for ia, (wa, za) in enumerate(layers)
                    for wb, zb in layers[ia + 1 :]
                )
    return out


def _random_scene(N: int, seed: int, spread: float = 0.03, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(N, 3, generator=g, dtype=dtype) - 0.5) * spread
    quats = torch.nn.functional.normalize(torch.randn(N, 4, generator=g, dtype=dtype), dim=-1)
    scales = 0.002 + 0.01 * torch.rand(N, 2, generator=g, dtype=dtype)
    opac = 0.05 + 0.9 * torch.rand(N, generator=g, dtype=dtype)
    colors = torch.rand(N, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, colors


# ---------------------------------------------------------------- analytic geometry
@pytest.mark.parametrize("eye", [(0.0, 0.0, 0.25), (0.17, -0.08, 0.13)], ids=["frontal", "oblique"])
def test_plane_depth_within_0p2mm(eye):
    # A tilted plane through c with normal nrm, tiled by 5 mm surfels 5 mm apart; each is a few
    # pixels wide (incidence 15° and 45°), so the 3D term wins wherever a surfel matters.
    nrm = torch.nn.functional.normalize(torch.tensor([0.2, -0.1, 1.0], dtype=F64), dim=0)
    c = torch.tensor([0.01, 0.0, 0.02], dtype=F64)
    q = _frames_from_normals(nrm[None])
    R = torch.tensor(Rotation.from_quat(q[0, [1, 2, 3, 0]].numpy()).as_matrix())
    g = torch.arange(-40, 41, dtype=F64) * 0.005
    gu, gv = torch.meshgrid(g, g, indexing="ij")
    means = c + gu.reshape(-1, 1) * R[:, 0] + gv.reshape(-1, 1) * R[:, 1]
    N = len(means)
    scales = torch.full((N, 2), 0.005, dtype=F64)
    cams = Cameras.look_at(
        torch.tensor(eye, dtype=F64), c, fov_deg=30, width=48, height=40, near=0.01, far=1.0
    )
    out = rasterize(
        means, q.expand(N, 4), scales, torch.full((N,), 0.9, dtype=F64), torch.ones(N, 3, dtype=F64), cams
    )
    o, d = cams.pixel_rays()
    lam = ((c - o[0]) @ nrm) / (d[0] @ nrm)  # analytic ray–plane depth (camera z: d has camera z = 1)
    m = out.alpha[0] > 0.5
    assert m.float().mean() > 0.95
    assert (out.depth_expected[0] - lam)[m].abs().max() < 2e-4
    assert (out.depth_median[0] - lam)[m].abs().max() < 2e-4
    # Normals face the camera and point along ±nrm.
    nrm_img = out.normals[0][m] / out.alpha[0][m, None]
    facing = nrm if float(nrm @ (o[0] - c)) > 0 else -nrm
    assert torch.allclose(nrm_img, facing.expand_as(nrm_img), atol=1e-6)


def test_sphere_depth_within_1mm():
    # 6000 tangent surfels on a 4 cm sphere: tangent planes stand off the sphere by
    # ~ spacing²/(2R), so depth is within 1 mm wherever the incidence is below 60°.
    Rs, N = 0.04, 6000
    k = torch.arange(N, dtype=F64) + 0.5  # Fibonacci lattice: even coverage
    zc = 1 - 2 * k / N
    phi = k * math.pi * (3 - math.sqrt(5))
    n = torch.stack([torch.sqrt(1 - zc**2) * torch.cos(phi), torch.sqrt(1 - zc**2) * torch.sin(phi), zc], -1)
    spacing = math.sqrt(4 * math.pi * Rs**2 / N)
    scales = torch.full((N, 2), spacing, dtype=F64)
    eyes = torch.tensor([[0.0, -0.2, 0.05], [0.15, 0.1, -0.09]], dtype=F64)
    cams = Cameras.look_at(
        eyes, torch.zeros(3, dtype=F64), fov_deg=30, width=64, height=64, near=0.01, far=1.0
    )
    out = rasterize(n * Rs, _frames_from_normals(n), scales, torch.full((N,), 0.95, dtype=F64), n.abs(), cams)
    o, d = cams.pixel_rays()
    b = (o[:, None, None] * d).sum(-1)
    a2 = (d * d).sum(-1)
    disc = b * b - a2 * ((o * o).sum(-1)[:, None, None] - Rs**2)
    lam = (-b - disc.clamp_min(0).sqrt()) / a2  # first ray–sphere hit, camera z
    hit_n = torch.nn.functional.normalize(o[:, None, None] + lam[..., None] * d, dim=-1)
    cos_inc = -(hit_n * torch.nn.functional.normalize(d, dim=-1)).sum(-1)
    m = (disc > 0) & (cos_inc > 0.5)  # away from the silhouette (incidence < 60°)
    assert m.sum() > 1000
    assert bool((out.alpha[m] > 0.5).all())
    assert (out.depth_expected - lam)[m].abs().max() < 1e-3
    assert (out.depth_median - lam)[m].abs().max() < 1e-3
    miss = torch.sqrt((o * o).sum(-1)[:, None, None] - b * b / a2) - Rs  # ray's clearance of the sphere
    assert bool((out.alpha[miss > 3e-3] < 0.5).all()) and bool((out.alpha[miss > 8e-3] == 0).all())


# ---------------------------------------------------------------- compositing by hand
def test_front_to_back_order_weights_and_depths():
    # Index 0 is behind index 1: the order comes from depth, not index.
    out = _render1([0.3, 0.2], [0.5, 0.6], background=torch.tensor([0.0, 0.0, 1.0], dtype=F64))
    assert out.alpha.item() == pytest.approx(0.6 + 0.4 * 0.5)
    assert out.rgb[0, 0, 0].tolist() == pytest.approx([0.2, 0.6, 0.2])  # .2 c0 + .6 c1 + .2 bg
    assert out.depth_expected.item() == pytest.approx((0.6 * 0.2 + 0.2 * 0.3) / 0.8)
    assert out.depth_median.item() == pytest.approx(0.2)  # T = 0.4 < 0.5 after the first
    assert out.normals[0, 0, 0].tolist() == pytest.approx([0.0, 0.0, -0.8])  # towards the camera
    assert out.distortion.item() == pytest.approx(0.6 * 0.2 * 0.1**2)  # w0 w1 (z0 − z1)²


def test_distortion_is_zero_for_one_layer_and_grows_with_the_gap():
    assert _render1([0.2], [0.7]).distortion.item() == pytest.approx(0.0, abs=1e-15)
    assert _render1([0.2, 0.2], [0.7, 0.7]).distortion.item() == pytest.approx(0.0, abs=1e-15)
    gaps = [_render1([0.2, 0.2 + g], [0.7, 0.7]).distortion.item() for g in (0.001, 0.002, 0.004)]
    w0, w1 = 0.7, 0.3 * 0.7
    assert gaps == pytest.approx([w0 * w1 * g * g for g in (0.001, 0.002, 0.004)], rel=1e-9)


def test_ties_by_index():
    out = _render1([0.2, 0.2], [0.5, 0.6])
    assert out.rgb[0, 0, 0, :2].tolist() == pytest.approx([0.5, 0.6 * 0.5])


def test_alpha_cap_and_skip_threshold():
    assert _render1([0.2], [0.9999]).alpha.item() == pytest.approx(0.99)
    # Opacity below 1/255 is skipped entirely; just above it is composited.
    out = _render1([0.1, 0.2], [0.0038, 0.5])
    assert out.alpha.item() == pytest.approx(0.5) and out.depth_expected.item() == pytest.approx(0.2)
    out = _render1([0.1, 0.2], [0.004, 0.5])
    assert out.alpha.item() == pytest.approx(0.004 + 0.996 * 0.5)
    assert out.depth_expected.item() == pytest.approx((0.004 * 0.1 + 0.498 * 0.2) / 0.502)


def test_transmittance_stop_keeps_the_crossing_surfel():
    # T: 1 → 0.01 → 5e-4 → 5e-5 (< 1e-4: stop). The 3rd is composited, the 4th is not.
    z = [0.1, 0.2, 2.0, 5.0]
    out = _render1(z, [0.99, 0.95, 0.9, 0.5], colors=torch.ones(4, 3, dtype=F64))
    w = [0.99, 0.01 * 0.95, 5e-4 * 0.9]
    assert out.alpha.item() == pytest.approx(sum(w), abs=1e-12)
    assert out.depth_expected.item() == pytest.approx(
        sum(a * b for a, b in zip(w, z, strict=False)) / sum(w), abs=1e-12
    )


def test_median_versus_expected_depth():
    out = _render1([0.2], [0.4])  # T never drops below 0.5
    assert out.depth_median.item() == 0.0 and out.depth_expected.item() == pytest.approx(0.2)
    out = _render1([0.2, 0.3, 0.4], [0.3, 0.3, 0.9])  # T: 0.7, 0.49 → median at the 2nd
    assert out.depth_median.item() == pytest.approx(0.3)
    w = [0.3, 0.21, 0.49 * 0.9]
    assert out.depth_expected.item() == pytest.approx((0.3 * 0.2 + 0.21 * 0.3 + w[2] * 0.4) / sum(w))
    empty = _render1([0.2], [0.001])
    assert empty.alpha.item() == 0.0 and empty.depth_expected.item() == 0.0


def test_near_and_far_skipping():
    cams = _one_pixel(near=0.1, far=0.25)
    out = _render1([0.05, 0.3, 0.2], [0.9, 0.9, 0.5], cams=cams)
    assert out.alpha.item() == pytest.approx(0.5) and out.depth_expected.item() == pytest.approx(0.2)


def test_centre_behind_near_skips_even_if_the_hit_is_in_range():
    # A surfel tilted 60° with its centre at z = 0.05 (< near = 0.1) off-axis: the axis ray
    # hits its plane at z ≈ 0.2 well inside the splat, but the centre rule skips it.
    th = math.radians(60)
    n = torch.tensor([[math.sin(th), 0.0, -math.cos(th)]], dtype=F64)
    tu = torch.tensor([math.cos(th), 0.0, math.sin(th)], dtype=F64)
    mean = torch.tensor([[0.0, 0.0, 0.2]], dtype=F64) - 0.15 / math.sin(th) * tu  # z = 0.2 − 0.15 = 0.05
    q = matrix_to_quaternion(torch.stack([tu, torch.cross(n[0], tu, dim=0), n[0]], -1))[None]
    args = (
        mean,
        q,
        torch.tensor([[0.2, 0.2]], dtype=F64),
        torch.tensor([0.9], dtype=F64),
        torch.ones(1, 3, dtype=F64),
    )
    lo = rasterize(*args, _one_pixel(near=0.01, far=1.0))
    assert lo.alpha.item() > 0.5 and lo.depth_expected.item() == pytest.approx(0.2)  # hit depth, not centre
    hi = rasterize(*args, _one_pixel(near=0.1, far=1.0))
    assert hi.alpha.item() == 0.0


def test_parallel_ray_uses_the_screen_term():
    q = matrix_to_quaternion(torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=F64))[None]  # normal +x
    means = torch.tensor([[0.0, 0.0, 0.5]], dtype=F64)
    out = rasterize(
        means,
        q,
        torch.full((1, 2), 0.01, dtype=F64),
        torch.tensor([0.7], dtype=F64),
        torch.ones(1, 3, dtype=F64),
        _one_pixel(),
    )
    assert out.alpha.item() == pytest.approx(0.7) and out.depth_expected.item() == pytest.approx(0.5)


def test_low_pass_footprint_of_a_tiny_surfel():
    # A 1 µm surfel 1 m away (1e-4 px): only the √2/2-px screen Gaussian remains.
    cams = _axis_camera(9, 9, 100.0)
    means = torch.tensor([[0.0, 0.0, 1.0]], dtype=F64)  # projects onto pixel (4, 4)'s centre
    out = rasterize(
        means,
        _facing_camera(1),
        torch.full((1, 2), 1e-6, dtype=F64),
        torch.tensor([0.9], dtype=F64),
        torch.ones(1, 3, dtype=F64),
        cams,
    )
    jj, ii = torch.meshgrid(torch.arange(9), torch.arange(9), indexing="ij")
    r2 = ((ii - 4) ** 2 + (jj - 4) ** 2).to(F64)
    expect = 0.9 * torch.exp(-r2)  # exp(−ρ2d / 2), ρ2d = 2 r²
    expect[expect < 1 / 255] = 0.0
    assert torch.allclose(out.alpha[0], expect, atol=1e-12)
    assert out.alpha[0, 4, 4].item() == pytest.approx(0.9)
    assert int((out.alpha[0] > 0).sum()) == 21  # r² ≤ 5: the centre, 4 + 4 + 4 + 8 neighbours
    assert torch.allclose(out.depth_expected[0][expect > 0], torch.ones(21, dtype=F64))
    assert out.alpha.sum().item() == pytest.approx(0.9 * math.pi, rel=0.02)  # ∫ = o·π px²


# ---------------------------------------------------------------- against brute force
def test_matches_brute_force_on_random_scenes():
    means, quats, scales, opac, colors = _random_scene(14, seed=3)
    eyes = torch.tensor([[0.0, 0.0, 0.12], [0.09, -0.05, 0.05], [0.0, 0.0, 0.016]], dtype=F64)
    cams = Cameras.look_at(
        eyes, torch.zeros(3, dtype=F64), fov_deg=45, width=9, height=7, near=0.005, far=0.13
    )
    bg = torch.tensor([0.2, 0.3, 0.4], dtype=F64)
    out = rasterize(means, quats, scales, opac, colors, cams, background=bg)
    ref = _brute_force(means, quats, scales, opac, colors, cams, bg.numpy())
    assert (ref["alpha"] > 0.3).mean() > 0.3  # a non-trivial scene
    for k in FIELDS:
        np.testing.assert_allclose(getattr(out, k).numpy(), ref[k], atol=1e-9, err_msg=k)


def test_chunking_and_culling_do_not_change_results():
    means, quats, scales, opac, colors = _random_scene(150, seed=5, spread=0.06)
    eyes = torch.tensor(
        [[0.0, 0.0, 0.15], [0.1, 0.08, 0.02], [0.0, 0.02, 0.02]], dtype=F64
    )  # last one very close
    cams = Cameras.look_at(
        eyes, torch.zeros(3, dtype=F64), fov_deg=60, width=23, height=19, near=0.003, far=0.2
    )
    params = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors)]
    ref = rasterize(*params, cams, cull=False)
    loss_ref = sum((getattr(ref, k) * (i + 1)).sum() for i, k in enumerate(FIELDS))
    g_ref = torch.autograd.grad(loss_ref, params)
    for kw in (
        {},
        {"max_pairs": 500},
        {"max_pairs": 1},  # one image row per chunk
        {"camera_chunk": 1},
    ):
        out = rasterize(*params, cams, **kw)
        for k in FIELDS:
            assert torch.allclose(getattr(out, k), getattr(ref, k), atol=1e-12), (kw, k)
        loss = sum((getattr(out, k) * (i + 1)).sum() for i, k in enumerate(FIELDS))
        for a, b in zip(torch.autograd.grad(loss, params), g_ref, strict=True):
            assert torch.allclose(a, b, atol=1e-9), kw
    assert (ref.alpha > 0.5).float().mean() > 0.2


def test_gradcheck_tiny_scene():
    means, quats, scales, opac, colors = _random_scene(3, seed=11, spread=0.01)
    cams = Cameras.look_at(
        torch.tensor([[0.0, 0.0, 0.08], [0.04, 0.02, 0.06]], dtype=F64), torch.zeros(3, dtype=F64),
        fov_deg=25, width=5, height=4, near=0.01, far=1.0,
    )  # fmt: skip

    def f(*p):
        out = rasterize(*p, cams)
        return out.rgb, out.alpha, out.depth_expected, out.depth_median, out.normals, out.distortion

    params = tuple(t.clone().requires_grad_(True) for t in (means, quats, scales, opac, colors))
    assert float(rasterize(*params, cams).alpha.detach().max()) > 0.5
    assert torch.autograd.gradcheck(f, params, eps=1e-7, atol=1e-5, rtol=1e-4, fast_mode=True)


def test_float32_per_camera_colours_and_background():
    means, quats, scales, opac, colors = (t.float() for t in _random_scene(50, seed=2))
    cams = Cameras.look_at(
        torch.tensor([[0.0, 0.0, 0.1], [0.1, 0.0, 0.0]]), torch.zeros(3), fov_deg=40, width=16, height=12
    )
    per_cam = torch.stack([colors, 1 - colors])
    bg = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    out = rasterize(means, quats, scales, opac, per_cam, cams, background=bg)
    assert out.rgb.dtype == torch.float32 and out.rgb.shape == (2, 12, 16, 3)
    one = rasterize(means, quats, scales, opac, 1 - colors, cams[1], background=bg[1])
    assert torch.allclose(out.rgb[1], one.rgb[0], atol=1e-6)
    corner = out.alpha == 0
    assert torch.allclose(out.rgb[corner], bg[:, None, None].expand(2, 12, 16, 3)[corner])
    empty = rasterize(means[:0], quats[:0], scales[:0], opac[:0], colors[:0], cams, background=bg)
    assert empty.alpha.abs().sum() == 0 and torch.allclose(empty.rgb[0], bg[0].expand(12, 16, 3))


def test_input_validation():
    means, quats, scales, opac, colors = _random_scene(4, seed=0)
    cams = _one_pixel()
    with pytest.raises(GshoiError, match="quats"):
        rasterize(means, quats[:, :3], scales, opac, colors, cams)
    with pytest.raises(GshoiError, match="scales"):
        rasterize(means, quats, scales[:2], opac, colors, cams)
    with pytest.raises(GshoiError, match="colors"):
        rasterize(means, quats, scales, opac, colors[:3], cams)
    with pytest.raises(GshoiError, match="background"):
        rasterize(means, quats, scales, opac, colors, cams, background=torch.zeros(4))
    with pytest.raises(GshoiError, match="Cameras"):
        rasterize(means, quats, scales, opac, colors, "camera")


def test_rasterize_gaussians_uses_dc_or_view_dependent_colours():
    from gshoi.gaussians import Gaussians

    means, quats, scales, opac, colors = _random_scene(30, seed=4)
    sh = torch.zeros(30, 4, 3, dtype=F64)
    sh[:, 0] = (colors - 0.5) / 0.28209479177387814
    sh[:, 3, 0] = 1.5  # a degree-1 band: red depends on the viewing direction
    g = Gaussians(means, quats, scales, opac, sh)
    eyes = torch.tensor([[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]], dtype=F64)
    cams = Cameras.look_at(eyes, torch.zeros(3, dtype=F64), fov_deg=40, width=12, height=10)
    dc = rasterize_gaussians(g, cams, view_dependent=False)
    ref = rasterize(means, quats, scales, opac, colors, cams)
    assert torch.allclose(dc.rgb, ref.rgb, atol=1e-12)
    vd = rasterize_gaussians(g, cams)
    per_cam = torch.stack([g.colors_from(e) for e in eyes])
    assert torch.allclose(vd.rgb, rasterize(means, quats, scales, opac, per_cam, cams).rgb, atol=1e-12)
    assert not torch.allclose(vd.rgb[..., 0], dc.rgb[..., 0])
    assert torch.equal(vd.alpha, dc.alpha)
