"""Fast depth renderer (gshoi.render.fast_depth) against the reference rasteriser, an independent
brute-force per-pixel loop written here from the shared semantics, analytic cases, and itself
(numba vs torch backend, culled vs unculled)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gshoi.errors import GshoiError, ShapeError
from gshoi.geometry import look_at, matrix_to_quaternion
from gshoi.render.camera import Cameras
from gshoi.render.culling import DEPTH_TOL as STOP_TOL
from gshoi.render.culling import surfel_bounds_np
from gshoi.render.fast_depth import DepthOutput, joint_cameras, render_depth
from gshoi.render.reference import rasterize

F64 = torch.float64
DEPTH_TOL = 1e-4  # 0.1 mm wherever alpha > 0.5
ALPHA_TOL = 1e-4


# ---------------------------------------------------------------- scenes
def _quats_from_normals(n: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
    """Unit quaternions whose rotation has column 2 = n and a random tangent: n [N, 3] → [N, 4]."""
    a = rng.normal(size=n.shape)
    tu = a - (a * n).sum(1, keepdims=True) * n
    tu /= np.linalg.norm(tu, axis=1, keepdims=True)
    tv = np.cross(n, tu)
    return matrix_to_quaternion(torch.from_numpy(np.stack([tu, tv, n], axis=-1)))


def _cams(eye, target, fov, W, H, near, far) -> Cameras:
    """Cameras with per-camera FoV (horizontal, square pixels) and near/far."""
    eye, target = torch.as_tensor(eye, dtype=F64), torch.as_tensor(target, dtype=F64)
    C = eye.shape[0]
    f = 0.5 * W / np.tan(np.radians(np.asarray(fov, dtype=np.float64)) / 2.0) * np.ones(C)
    K = torch.zeros(C, 3, 3, dtype=F64)
    K[:, 0, 0] = K[:, 1, 1] = torch.from_numpy(f)
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = W / 2, H / 2, 1.0
    return Cameras(
        look_at(eye, target), K, W, H, torch.as_tensor(near, dtype=F64), torch.as_tensor(far, dtype=F64)
    )


def cloud_scene(seed: int, n: int = 300, C: int = 12, W: int = 13, H: int = 9):
    """Random surfels in a 4 cm ball (anisotropic, some huge), cameras 6–10 cm away, near/far cutting it."""
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(n, 3)) * 0.015
    quats = torch.from_numpy(rng.normal(size=(n, 4)))
    scales = rng.uniform(0.5e-3, 6e-3, size=(n, 2))
    scales[: n // 30] = rng.uniform(0.01, 0.03, size=(n // 30, 2))  # a few huge ones
    opac = rng.uniform(0.02, 0.99, size=n)
    d = rng.normal(size=(C, 3))
    eye = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.06, 0.1, (C, 1))
    target = means[rng.integers(0, n, C)]
    near = rng.uniform(1e-3, 0.05, C)
    far = near + rng.uniform(0.02, 0.2, C)
    cams = _cams(eye, target, rng.uniform(15, 70, C), W, H, near, far)
    return torch.from_numpy(means), quats, torch.from_numpy(scales), torch.from_numpy(opac), cams


def sphere_scene(seed: int, n: int = 1500, C: int = 16, W: int = 8, H: int = 8, inside: int = 2):
    """Surfels tangent to a 3 cm sphere (a few scattered inside); J2GS-like tiny-FoV cameras 2–10 mm out."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    nrm = d / np.linalg.norm(d, axis=1, keepdims=True)
    radius = 0.03 - np.where(rng.random(n) < 0.15, rng.uniform(0, 3e-3, n), 0.0)
    means = nrm * radius[:, None]
    spacing = math.sqrt(4 * math.pi * 0.03**2 / n)
    scales = spacing * rng.uniform(0.5, 1.1, size=(n, 2))
    opac = rng.uniform(0.3, 0.99, size=n)
    a = rng.integers(0, n, C)
    lat = rng.normal(size=(C, 3)) * 0.004
    eye = nrm[a] * (0.03 + rng.uniform(2e-3, 10e-3, (C, 1))) + lat
    eye[:inside] = nrm[a[:inside]] * 0.02  # joints inside the object
    target = means[a]
    near = np.full(C, 1e-3)
    far = np.where(rng.random(C) < 0.5, rng.uniform(5e-3, 0.03, C), 1.0)  # GDP-like short far planes
    cams = _cams(eye, target, rng.uniform(2, 5, C), W, H, near, far)
    return (torch.from_numpy(means), _quats_from_normals(nrm, rng), torch.from_numpy(scales),
            torch.from_numpy(opac), cams)  # fmt: skip


def plane_scene(seed: int, C: int = 8, W: int = 10, H: int = 7):
    """A jittered grid of surfels on z = 0 seen at grazing angles (nearly parallel rays)."""
    rng = np.random.default_rng(seed)
    g = np.linspace(-0.03, 0.03, 25)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) + rng.normal(size=(625, 2)) * 5e-4
    n = len(xy)
    means = np.concatenate([xy, rng.normal(size=(n, 1)) * 2e-4], 1)
    nrm = np.tile([0.0, 0.0, 1.0], (n, 1))
    scales = rng.uniform(1e-3, 2.5e-3, size=(n, 2))
    opac = rng.uniform(0.3, 0.95, n)
    ang = np.radians(rng.uniform(0.5, 8.0, C))
    az = rng.uniform(0, 2 * np.pi, C)
    dist = rng.uniform(0.03, 0.06, C)
    eye = np.stack([np.cos(az) * np.cos(ang), np.sin(az) * np.cos(ang), np.sin(ang)], 1) * dist[:, None]
    target = np.zeros((C, 3))
    cams = _cams(eye, target, rng.uniform(5, 30, C), W, H, np.full(C, 1e-3), np.full(C, 1.0))
    return (torch.from_numpy(means), _quats_from_normals(nrm, rng), torch.from_numpy(scales),
            torch.from_numpy(opac), cams)  # fmt: skip


def edge_scene(seed: int, C: int = 6, W: int = 9, H: int = 11):
    """Faint surfels hugging a camera's frustum sides, near and far planes: the culling's worst case.

    Centres sit just outside the frustum (by up to their footprint radius) or just in front
    of / behind near and far, with low opacities so every one of them matters.
    """
    rng = np.random.default_rng(seed)
    fov = rng.uniform(3, 40, C)
    near, far = rng.uniform(2e-3, 0.01, C), rng.uniform(0.03, 0.06, C)
    eye = np.zeros((C, 3))
    dirs = rng.normal(size=(C, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    cams = _cams(eye, dirs, fov, W, H, near, far)
    means, normals, scales = [], [], []
    for c in range(C):
        R = cams.viewmats[c, :3, :3].numpy()
        K = cams.Ks[c].numpy()
        m = 120
        s = rng.uniform(2e-4, 3e-3, size=(m, 2))
        r = 3.33 * s.max(1)
        z = rng.uniform(near[c] - 2e-3, far[c] + 4e-3, m)
        # a point on the frustum side at depth z, pushed out by up to r (in camera space)
        side = rng.integers(0, 4, m)
        px = np.where(side == 0, 0.0, np.where(side == 1, W, rng.uniform(0, W, m)))
        py = np.where(side == 2, 0.0, np.where(side == 3, H, rng.uniform(0, H, m)))
        ray = np.stack([(px - K[0, 2]) / K[0, 0], (py - K[1, 2]) / K[1, 1], np.ones(m)], 1)
        out = np.stack([np.where(side == 0, -1, np.where(side == 1, 1, 0)),
                        np.where(side == 2, -1, np.where(side == 3, 1, 0)), np.zeros(m)], 1)  # fmt: skip
        pc = ray * z[:, None] + out * (r * rng.uniform(0.0, 1.1, m))[:, None]
        means.append(pc @ R)  # camera → world (eye at the origin)
        nn = rng.normal(size=(m, 3))
        normals.append(nn / np.linalg.norm(nn, axis=1, keepdims=True))
        scales.append(s)
    means, normals, scales = (np.concatenate(x) for x in (means, normals, scales))
    opac = rng.uniform(0.01, 0.15, len(means))
    return (torch.from_numpy(means), _quats_from_normals(normals, rng), torch.from_numpy(scales),
            torch.from_numpy(opac), cams)  # fmt: skip


SCENES = [("cloud", cloud_scene), ("sphere", sphere_scene), ("plane", plane_scene), ("edge", edge_scene)]


# ---------------------------------------------------------------- independent brute force
def brute_force(means, quats, scales, opac, cams: Cameras, eps: float = 0.0) -> dict[str, np.ndarray]:
    """Per-pixel loop straight from the semantics (numpy float64, scipy rotations, 3×3 solves).

    eps > 0 adds the early stop of fast_depth: before each surfel, stop once T < ½ and
    T·max(zhi − D, D − zlo) < eps (zlo = max(near, centre z − r_max); zhi = min(far, far side of
    the bounding sphere of the visible centres + r_max)).
    """
    m, s, o = (np.asarray(x, dtype=np.float64) for x in (means, scales, opac))
    _, r3d, _ = surfel_bounds_np(s, o)
    vis = r3d >= 0
    r_max = float(r3d.max()) if vis.any() else 0.0
    if vis.any():
        lo, hi = m[vis].min(0), m[vis].max(0)
        sph_c = 0.5 * (lo + hi)
        sph_r = float(np.linalg.norm(m[vis] - sph_c, axis=1).max()) * (1 + 1e-9) + 1e-12
    else:
        sph_c, sph_r = np.zeros(3), 0.0
    q = np.asarray(quats, dtype=np.float64)
    rot = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix() if len(q) else np.zeros((0, 3, 3))
    C, H, W = len(cams), cams.height, cams.width
    out = {k: np.zeros((C, H, W)) for k in ("depth_expected", "depth_median", "alpha")}
    for c in range(C):
        V, K = cams.viewmats[c].numpy(), cams.Ks[c].numpy()
        near, far = float(cams.near[c]), float(cams.far[c])
        pc = m @ V[:3, :3].T + V[:3, 3]
        rc = np.einsum("ij,njk->nik", V[:3, :3], rot)
        order = np.lexsort((np.arange(len(m)), pc[:, 2]))  # centre z, ties by index
        order = order[pc[order, 2] > near]
        zhi = min(far, float(V[2, :3] @ sph_c + V[2, 3]) + sph_r + r_max)
        for j in range(H):
            for i in range(W):
                d = np.array([(i + 0.5 - K[0, 2]) / K[0, 0], (j + 0.5 - K[1, 2]) / K[1, 1], 1.0])
                T, sw, swz, med = 1.0, 0.0, 0.0, 0.0
                for k in order:
                    zlo = max(near, pc[k, 2] - r_max)
                    if eps > 0 and T < 0.5 and T * max(zhi * sw - swz, swz - zlo * sw) < eps * sw:
                        break
                    tu, tv, n = rc[k][:, 0], rc[k][:, 1], rc[k][:, 2]
                    # hit = λ d = p + a tu + b tv  ⇔  [d, −tu, −tv] (λ, a, b) = p
                    dn = float(n @ d)
                    if abs(dn) < 1e-8 * np.linalg.norm(d):
                        rho3, lam = np.inf, 0.0
                    else:
                        lam, a, b = np.linalg.solve(np.stack([d, -tu, -tv], 1), pc[k])
                        rho3 = (a / s[k, 0]) ** 2 + (b / s[k, 1]) ** 2
                    proj = K @ pc[k]
                    rho2 = 2.0 * ((i + 0.5 - proj[0] / proj[2]) ** 2 + (j + 0.5 - proj[1] / proj[2]) ** 2)
                    rho, z = (rho3, lam) if rho3 <= rho2 else (rho2, pc[k, 2])
                    alpha = min(0.99, o[k] * math.exp(-0.5 * rho))
                    if alpha < 1 / 255 or z < near or z > far:
                        continue
                    w = alpha * T
                    sw, swz = sw + w, swz + w * z
                    Tn = T * (1 - alpha)
                    if Tn < 0.5 <= T:
                        med = z
                    T = Tn
                    if T < 1e-4:
                        break
                out["depth_expected"][c, j, i] = swz / sw if sw > 0 else 0.0
                out["depth_median"][c, j, i] = med
                out["alpha"][c, j, i] = 1.0 - T
    return out


# ---------------------------------------------------------------- comparisons
def _as_np(x) -> dict[str, np.ndarray]:
    if isinstance(x, dict):
        return x
    return {k: getattr(x, k).detach().double().numpy() for k in ("depth_expected", "depth_median", "alpha")}


def assert_agree(got, want, *, what: str, min_opaque: float = 0.0, stopped: float = 0.0):
    """alpha within 1e-4 everywhere; both depths within 0.1 mm where the expected alpha > 0.5.

    stopped = ε > 0: ``got`` used the early stop and ``want`` did not. Then the expected depth
    must be within ε (+ rounding) where alpha > 0.5, the median as before, and alpha may only
    fall short (never above ``want``) on pixels that stopped with alpha > 0.5.
    """
    g, w = _as_np(got), _as_np(want)
    da = g["alpha"] - w["alpha"]
    if stopped > 0:
        assert da.max() <= ALPHA_TOL, f"{what}: alpha above the unstopped render by {da.max():.3g}"
        short = da < -ALPHA_TOL
        assert (g["alpha"][short] > 0.5).all(), f"{what}: a pixel stopped early with alpha ≤ 0.5"
    else:
        worst = np.unravel_index(np.abs(da).argmax(), da.shape)
        assert np.abs(da).max() <= ALPHA_TOL, f"{what}: alpha differs by {np.abs(da).max():.3g} at {worst}"
    mask = w["alpha"] > 0.5
    assert mask.mean() >= min_opaque, (
        f"{what}: only {mask.mean():.2f} of pixels opaque; the scene tests little"
    )
    for k in ("depth_expected", "depth_median"):
        tol = stopped + 1e-9 if (stopped > 0 and k == "depth_expected") else DEPTH_TOL
        dd = np.abs(g[k] - w[k])[mask]
        assert dd.size == 0 or dd.max() <= tol, f"{what}: {k} differs by {dd.max() * 1e3:.4f} mm"
    for k, v in g.items():
        assert np.isfinite(v).all(), f"{what}: {k} has NaN/Inf"


def _ref(means, quats, scales, opac, cams):
    return rasterize(means, quats, scales, opac, torch.ones(len(means), 3, dtype=means.dtype), cams)


# ---------------------------------------------------------------- tests
@pytest.mark.parametrize("name,scene", SCENES)
@pytest.mark.parametrize("seed", [0, 1])
def test_agrees_with_reference_rasteriser(name, scene, seed):
    args = scene(seed)
    ref = _ref(*args)
    for backend in ("numba", "torch"):
        out = render_depth(*args, backend=backend, depth_tol=0.0)
        assert isinstance(out, DepthOutput) and out.alpha.dtype == F64
        assert_agree(
            out, ref, what=f"{name}/{seed}/{backend} vs reference", min_opaque=0.05 if name != "edge" else 0
        )
        stop = render_depth(*args, backend=backend)  # the default early stop
        assert_agree(stop, ref, what=f"{name}/{seed}/{backend} stopped vs reference", stopped=STOP_TOL)
    # the scenes are not trivial: some pixels opaque, some not fully
    a = ref.alpha.numpy()
    assert (a > 0.5).any() and (a < 0.99).any()


@pytest.mark.parametrize("name,scene", SCENES)
def test_agrees_with_brute_force_loop(name, scene):
    means, quats, scales, opac, cams = scene(2)
    cams = cams[: 4 if name != "edge" else 3]
    want = brute_force(means, quats, scales, opac, cams)
    for backend in ("numba", "torch"):
        got = render_depth(means, quats, scales, opac, cams, backend=backend, depth_tol=0.0)
        assert_agree(got, want, what=f"{name} {backend}")
    assert_agree(_ref(means, quats, scales, opac, cams), want, what=f"{name} reference")
    # the early stop: the same rule in the per-pixel loop gives the same pixels
    want_stop = brute_force(means, quats, scales, opac, cams, eps=STOP_TOL)
    for backend in ("numba", "torch"):
        got = render_depth(means, quats, scales, opac, cams, backend=backend)
        assert_agree(got, want_stop, what=f"{name} {backend} with the stop rule")
        assert_agree(got, want, what=f"{name} {backend} stopped vs unstopped", stopped=STOP_TOL)


@pytest.mark.parametrize("name,scene", SCENES)
def test_culling_changes_nothing(name, scene):
    """Culled and unculled renders are the same to rounding: no contributing surfel is dropped."""
    args = scene(3)
    for backend in ("numba", "torch"):
        a = _as_np(render_depth(*args, backend=backend, cull=True))
        b = _as_np(render_depth(*args, backend=backend, cull=False))
        for k in a:
            assert np.abs(a[k] - b[k]).max() <= 1e-9, f"{name}/{backend}: {k} changes with culling"
    if name == "edge":  # surfels centred outside the frustum do reach edge pixels
        assert (b["alpha"] > 0.01).mean() > 0.2


def test_numba_and_torch_agree_on_many_tiny_cameras():
    means, quats, scales, opac, cams = sphere_scene(4, n=3000, C=160, W=16, H=16, inside=12)
    a = _as_np(render_depth(means, quats, scales, opac, cams, backend="numba"))
    b = _as_np(render_depth(means, quats, scales, opac, cams, backend="torch"))
    for k in a:
        assert np.abs(a[k] - b[k]).max() <= 1e-9, k
    assert (a["alpha"] > 0.5).mean() > 0.5


@pytest.mark.parametrize("W,H", [(1, 1), (3, 5), (8, 8), (17, 9), (24, 16)])
def test_image_sizes_and_tiles(W, H):
    means, quats, scales, opac, cams = sphere_scene(5, n=800, C=6, W=W, H=H)
    cams = _cams(cams.centers, means[:6], 25.0, W, H, cams.near, cams.far)
    out = render_depth(means, quats, scales, opac, cams, backend="numba")
    assert out.alpha.shape == (6, H, W)
    assert_agree(out, _ref(means, quats, scales, opac, cams), what=f"{W}x{H}", stopped=STOP_TOL)


def test_float32_inputs():
    means, quats, scales, opac, cams = sphere_scene(6, C=10)
    f32 = [t.float() for t in (means, quats, scales, opac)]
    out = render_depth(*f32, cams.to(dtype=torch.float32), depth_tol=0.0)
    assert out.depth_expected.dtype == torch.float32
    ref = _as_np(_ref(means, quats, scales, opac, cams))
    got = _as_np(out)
    # float32 inputs round the geometry (~1e-7 relative), so allow rare threshold flips
    da = np.abs(got["alpha"] - ref["alpha"])
    assert np.mean(da <= ALPHA_TOL) > 0.995 and da.max() < 0.02
    mask = ref["alpha"] > 0.5
    dd = np.abs(got["depth_median"] - ref["depth_median"])[mask]
    assert np.mean(dd <= DEPTH_TOL) > 0.995


def test_tiny_surfel_gives_the_screen_low_pass_footprint():
    """A point-like surfel at a pixel centre: α = o there, o·e^{−1} one pixel away (ρ2d = 2|Δ|²)."""
    W = H = 9
    f = 50.0
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=F64)
    cams = Cameras(torch.eye(4, dtype=F64), K, W, H, 0.01, 10.0)
    z = 0.5
    means = torch.tensor([[1.0 / f * z, 1.0 / f * z, z]], dtype=F64)  # projects to pixel (5, 5)'s centre
    out = render_depth(means, torch.tensor([[1.0, 0, 0, 0]], dtype=F64), torch.full((1, 2), 1e-7, dtype=F64),
                       torch.tensor([0.8], dtype=F64), cams)  # fmt: skip
    a = out.alpha[0].numpy()
    assert a[5, 5] == pytest.approx(0.8, abs=1e-12)
    assert a[5, 6] == pytest.approx(0.8 * math.exp(-1.0), abs=1e-12)
    assert a[6, 6] == pytest.approx(0.8 * math.exp(-2.0), abs=1e-12)
    assert a[5, 7] == pytest.approx(0.8 * math.exp(-4.0), abs=1e-12)
    assert a[5, 8] == 0.0  # e^{−9}·0.8 < 1/255
    assert out.depth_expected[0, 5, 5].item() == pytest.approx(z, abs=1e-12)
    assert out.depth_median[0, 5, 5].item() == pytest.approx(z, abs=1e-12)


def test_plane_of_surfels_renders_its_depth():
    """Dense surfels on the plane z = 5 cm (tilted camera): depth is the ray–plane distance."""
    rng = np.random.default_rng(7)
    g = np.linspace(-0.04, 0.04, 60)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    n = len(xy)
    means = torch.from_numpy(np.concatenate([xy, np.full((n, 1), 0.05)], 1))
    quats = _quats_from_normals(np.tile([0.0, 0.0, -1.0], (n, 1)), rng)
    scales = torch.full((n, 2), 1.5e-3, dtype=F64)
    opac = torch.full((n,), 0.9, dtype=F64)
    cams = _cams([[0.004, -0.003, 0.0]], [[0.0, 0.002, 0.05]], 30.0, 16, 12, 1e-3, 1.0)
    out = render_depth(means, quats, scales, opac, cams)
    _, dirs = cams.pixel_rays()
    t = (0.05 - cams.centers[0, 2]) / dirs[0, ..., 2]  # world hit = centre + t·dir; camera z = t
    assert (out.alpha > 0.999).all()
    assert torch.allclose(out.depth_expected[0], t, atol=1e-9)
    assert torch.allclose(out.depth_median[0], t, atol=1e-9)


def test_empty_and_fully_culled_scenes_render_zeros():
    means, quats, scales, opac, cams = cloud_scene(8)
    for args in (
        (means[:0], quats[:0], scales[:0], opac[:0]),  # no surfels
        (means, quats, scales, torch.full_like(opac, 1 / 300)),  # never reach α ≥ 1/255
        (means + 10.0, quats, scales, opac),  # far away, beyond every far plane
    ):
        for backend in ("numba", "torch"):
            out = render_depth(*args, cams, backend=backend)
            for k in ("depth_expected", "depth_median", "alpha"):
                t = getattr(out, k)
                assert t.shape == (len(cams), cams.height, cams.width) and (t == 0).all(), (backend, k)
    # everything behind the camera
    cams1 = _cams([[0.0, 0.0, 0.1]], [[0.0, 0.0, 0.2]], 40.0, 8, 8, 1e-3, 1.0)
    assert (render_depth(means, quats, scales, opac, cams1).alpha == 0).all()


def test_degenerate_geometry_is_nan_free():
    """Camera inside a surfel's plane, rays parallel to planes, camera on a surfel centre."""
    eye = torch.tensor([[0.0, 0.0, 0.0]], dtype=F64)
    cams = _cams(eye, [[0.0, 1.0, 0.0]], 60.0, 12, 12, 1e-4, 10.0)
    means = torch.tensor([[0.0, 0.05, 0.0], [0.0, 0.05, 0.001], [0.0, 0.0, 0.0], [0.0, 0.02, 0.0]], dtype=F64)
    nz = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    quats = _quats_from_normals(nz, np.random.default_rng(0))
    scales = torch.tensor([[0.02, 0.02], [1e-9, 0.01], [0.01, 0.01], [1e-3, 1e-3]], dtype=F64)
    opac = torch.full((4,), 0.9, dtype=F64)
    ref = _ref(means, quats, scales, opac, cams)
    for backend in ("numba", "torch"):
        out = render_depth(means, quats, scales, opac, cams, backend=backend)
        assert_agree(out, ref, what=backend, stopped=STOP_TOL)
    assert (ref.alpha > 0).any()


def test_grid_cache_follows_in_place_changes():
    means, quats, scales, opac, cams = sphere_scene(9, C=6)
    before = render_depth(means, quats, scales, opac, cams).depth_expected.clone()
    means += 0.004  # in place: the cached spatial index must not be reused
    after = render_depth(means, quats, scales, opac, cams).depth_expected
    fresh = render_depth(means.clone(), quats, scales, opac, cams).depth_expected
    assert torch.equal(after, fresh) and not torch.equal(before, after)


def test_joint_cameras_point_at_their_targets():
    rng = np.random.default_rng(10)
    eyes = torch.from_numpy(rng.normal(size=(5, 3)) * 0.05)
    targets = torch.from_numpy(rng.normal(size=(5, 3)) * 0.05)
    far = torch.linspace(0.02, 0.06, 5, dtype=F64)
    cams = joint_cameras(eyes, targets, fov_deg=3.0, size=16, near=1e-3, far=far)
    assert len(cams) == 5 and cams.width == cams.height == 16
    assert torch.equal(cams.far, far) and torch.all(cams.near == 1e-3)
    pix, z = cams.project(targets[:, None, :].expand(5, 1, 3).reshape(5, 1, 3))
    assert torch.allclose(pix[:, 0], torch.full((5, 2), 8.0, dtype=F64), atol=1e-9)
    assert torch.allclose(z[:, 0], (targets - eyes).norm(dim=1))
    f = cams.Ks[0, 0, 0].item()
    assert 2 * math.degrees(math.atan(8.0 / f)) == pytest.approx(3.0)
    with pytest.raises(ShapeError):
        joint_cameras(eyes, targets[:3], fov_deg=3.0, size=16)


def test_input_validation():
    means, quats, scales, opac, cams = cloud_scene(11, n=20, C=2)
    with pytest.raises(ShapeError):
        render_depth(means[:, :2], quats, scales, opac, cams)
    with pytest.raises(ShapeError):
        render_depth(means, quats[:5], scales, opac, cams)
    with pytest.raises(GshoiError, match="backend"):
        render_depth(means, quats, scales, opac, cams, backend="cuda-magic")
    with pytest.raises(GshoiError, match="NaN"):
        render_depth(means * float("nan"), quats, scales, opac, cams)
    with pytest.raises(GshoiError, match="positive"):
        render_depth(means, quats, -scales, opac, cams)


@pytest.mark.parametrize("eps", [2e-5, 5e-4, 5e-3])
def test_early_stop_moves_expected_depth_by_at_most_its_tolerance(eps):
    """Stopped vs unstopped (depth_tol=0) on many J2GS-like cameras: |ΔD| ≤ ε where alpha > 0.5,
    the median unchanged, the rule actually firing (and using a good part of its budget), and
    both backends stopping at the same surfels."""
    means, quats, scales, opac, cams = sphere_scene(12, n=3000, C=120, W=16, H=16, inside=10)
    full = _as_np(render_depth(means, quats, scales, opac, cams, depth_tol=0.0))
    mask = full["alpha"] > 0.5
    outs = {}
    for backend in ("numba", "torch"):
        got = outs[backend] = _as_np(
            render_depth(means, quats, scales, opac, cams, backend=backend, depth_tol=eps)
        )
        dd = np.abs(got["depth_expected"] - full["depth_expected"])[mask]
        assert dd.max() <= eps * (1 + 1e-9), f"{backend}: expected depth moved {dd.max() * 1e3:.4f} mm > ε"
        assert dd.max() >= 0.05 * eps, f"{backend}: the bound is never approached ({dd.max():.3g} m)"
        assert np.abs(got["depth_median"] - full["depth_median"]).max() <= 1e-12
        short = full["alpha"] - got["alpha"]
        assert (short > 1e-6).mean() > 0.1, "the stop rule hardly fires"
        assert short.min() >= -1e-12 and (got["alpha"][short > 1e-12] > 0.5).all()
    for k in full:
        assert np.abs(outs["numba"][k] - outs["torch"][k]).max() <= 1e-9, k


def test_early_stop_two_planes_analytic():
    """A front plane 30 mm before an opaque back plane, camera looking straight at them.

    With zhi = far side of the centres' bounding sphere + r_max, the rule drops the back plane
    where T_front·(zhi − z_front) < ε (D = z_front exactly: every front hit is at z_front) and
    must keep it where that product is ≫ ε; the unstopped depth is the analytic mix of the two.
    """
    rng = np.random.default_rng(13)
    g = np.linspace(-0.02, 0.02, 41)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    n = len(xy)
    z_front, z_back = 0.05, 0.08
    means = torch.from_numpy(np.concatenate(
        [np.concatenate([xy, np.full((n, 1), z_front)], 1), np.concatenate([xy, np.full((n, 1), z_back)], 1)]
    ))  # fmt: skip
    quats = _quats_from_normals(np.tile([0.0, 0.0, -1.0], (2 * n, 1)), rng)
    scales = torch.full((2 * n, 2), 2e-3, dtype=F64)
    cams = _cams([[0.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]], 2.0, 8, 8, 1e-3, 1.0)
    _, r3d, _ = surfel_bounds_np(scales.numpy(), np.array([0.9]))
    zhi = 0.065 + float(np.linalg.norm([0.02, 0.02, 0.015])) + float(r3d[0])
    for o_front, drops in ((0.29, True), (0.08, False)):
        o = torch.from_numpy(np.concatenate([np.full(n, o_front), np.full(n, 0.9)]))
        front = render_depth(means, quats, scales, o * (means[:, 2] < 0.06), cams, depth_tol=0.0)
        T1 = 1.0 - front.alpha.numpy()  # transmittance behind the front plane
        bound = T1 * (zhi - z_front)
        if drops:  # the scene is what the case needs: T_STOP not reached, the bound below ε
            assert (T1 > 2e-4).all() and (bound < 0.9 * STOP_TOL).all(), (T1.min(), bound.max())
        else:
            assert (bound > 100 * STOP_TOL).all()
        full = _as_np(render_depth(means, quats, scales, o, cams, depth_tol=0.0))
        T2 = (1 - full["alpha"]) / T1  # behind the back plane
        mix = ((1 - T1) * z_front + T1 * (1 - T2) * z_back) / (1 - T1 + T1 * (1 - T2))
        assert np.abs(full["depth_expected"] - mix).max() < 1e-9
        stop = _as_np(render_depth(means, quats, scales, o, cams))
        dd = np.abs(stop["depth_expected"] - full["depth_expected"])
        assert dd.max() <= STOP_TOL
        if drops:
            assert np.abs(stop["depth_expected"] - z_front).max() < 1e-12
            assert np.abs(dd - (mix - z_front)).max() < 1e-9  # exactly the back plane's share is lost
        else:
            assert (stop["depth_expected"] > z_front + 1e-3).all()  # the back plane is in


def test_float32_compositing_with_the_early_stop_stays_in_budget():
    """float32 inputs composite in float32 (numba): within ε + 1e-6 m of the float64 unstopped
    render where alpha > 0.5 (rounding plus rare stop flips), medians and alphas as the f64 run."""
    means, quats, scales, opac, cams = sphere_scene(14, n=3000, C=120, W=16, H=16, inside=10)
    f32 = [t.float() for t in (means, quats, scales, opac)]
    c32 = cams.to(dtype=torch.float32)
    got = _as_np(render_depth(*f32, c32))
    assert render_depth(*f32, c32).alpha.dtype == torch.float32
    full = _as_np(render_depth(means, quats, scales, opac, cams, depth_tol=0.0))
    stop64 = _as_np(render_depth(means, quats, scales, opac, cams))
    mask = full["alpha"] > 0.5
    dd = np.abs(got["depth_expected"] - full["depth_expected"])[mask]
    assert dd.max() <= STOP_TOL + 1e-6, dd.max()
    d64 = np.abs(got["depth_expected"] - stop64["depth_expected"])[mask]
    assert np.quantile(d64, 0.99) < 1e-6  # but for stop flips, float32 rounding only
    dm = np.abs(got["depth_median"] - full["depth_median"])[mask]
    assert np.mean(dm < 1e-6) > 0.995
    assert np.abs(got["alpha"] - stop64["alpha"]).max() < 0.02
