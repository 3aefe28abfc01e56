"""gshoi.reprs: anchor selection (Eq. 5), J2GS and anchor-baseline features, training cache."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch
import trimesh

from gshoi.errors import GshoiError
from gshoi.gaussians.core import Gaussians
from gshoi.reprs import get_representation, select_anchors, window_starts


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def sphere_gaussians(radius: float = 0.04, n: int = 3000, seed: int = 0) -> Gaussians:
    """Surfels ON a sphere (Fibonacci lattice), tangent, sized to overlap their neighbours."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = math.pi * (1 + 5**0.5) * i
    u = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    spacing = math.sqrt(4 * math.pi * radius**2 / n)
    u_t = torch.as_tensor(u, dtype=torch.float32)
    return Gaussians.from_points(radius * u_t, u_t, scales=spacing, opacities=0.95)


def window_near(point, F: int = 4, spread: float = 0.01, seed: int = 0) -> torch.Tensor:
    g = gen(seed)
    return torch.as_tensor(point, dtype=torch.float32) + spread * torch.randn(F, 21, 3, generator=g)


# ----------------------------------------------------------------------------- anchors (Eq. 5)
def test_anchors_within_tc_when_enough_and_seeded():
    g = sphere_gaussians()
    J = window_near([0.045, 0.0, 0.0])
    sel = select_anchors(J, g.means, 16, generator=gen(1))
    assert not sel.fallback and sel.near_count >= 16 and len(set(sel.index.tolist())) == 16
    # brute force: distance of each chosen centre to the nearest trajectory point
    d = torch.cdist(g.means[sel.index].double(), J.reshape(-1, 3).double()).min(1).values
    assert bool((d <= 0.01).all())
    near = torch.cdist(g.means.double(), J.reshape(-1, 3).double()).min(1).values <= 0.01
    assert sel.near_count == int(near.sum())
    again = select_anchors(J, g.means, 16, generator=gen(1))
    other = select_anchors(J, g.means, 16, generator=gen(2))
    assert torch.equal(sel.index, again.index) and not torch.equal(sel.index, other.index)


def test_anchor_fallback_takes_the_nearest():
    g = sphere_gaussians()
    J = torch.tensor([0.2, 0.0, 0.0]).expand(3, 21, 3).clone()  # 16 cm from the surface: nothing near
    sel = select_anchors(J, g.means, 8, generator=gen(0))
    assert sel.fallback and sel.near_count == 0
    d = (g.means - J[0, 0]).norm(dim=-1)
    assert set(sel.index.tolist()) == set(torch.argsort(d)[:8].tolist())
    tiny = Gaussians.from_points(torch.tensor([[0.0, 0, 0], [0.01, 0, 0]]))
    sel = select_anchors(J, tiny.means, 5, generator=gen(0))  # fewer Gaussians than anchors
    assert len(sel.index) == 5 and set(sel.index.tolist()) == {0, 1}


# ----------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("name", ["j2gs", "anchor"])
def test_decode_encode_round_trip(name):
    rep = get_representation(name, n_anchors=8, **({"size": 4} if name == "j2gs" else {}))
    assert get_representation(**rep.config).config == rep.config
    g = sphere_gaussians()
    J = window_near([0.05, 0.0, 0.0], F=3)
    ctx = rep.context(J, g, generator=gen(0))
    x = rep.encode(J, ctx)
    assert x.shape == (3, 21, rep.num_anchors, rep.channels) and x.dtype == torch.float32
    assert torch.allclose(rep.decode(x, ctx), J, atol=1e-6)
    # other joints through the same context round-trip too (the denoiser's output)
    J2 = J + 0.01 * torch.randn(J.shape, generator=gen(5))
    assert torch.allclose(rep.decode(rep.encode(J2, ctx), ctx), J2, atol=1e-6)
    with pytest.raises(GshoiError):
        rep.encode(J[:, :20], ctx)


def test_unknown_representation_and_bad_settings():
    with pytest.raises(GshoiError):
        get_representation("nope")
    with pytest.raises(GshoiError):
        get_representation("j2gs", size=0)
    with pytest.raises(GshoiError):
        get_representation("anchor", colour="red")


# ----------------------------------------------------------------------------- anchor baseline
def test_anchor_features_match_brute_force():
    rep = get_representation("anchor", n_anchors=6)
    g = sphere_gaussians()
    J = window_near([0.0, 0.045, 0.0], F=2)
    ctx = rep.context(J, g, generator=gen(3))
    x = rep.encode(J, ctx)
    normals = g.normals
    for f in range(2):
        for k in (0, 7, 20):
            for i, a in enumerate(ctx.anchor_idx.tolist()):
                off = (J[f, k] - g.means[a]).double()
                expect = torch.cat([off, (off * normals[a].double()).sum().reshape(1)]) / rep.scale
                assert torch.allclose(x[f, k, i].double(), expect, atol=1e-5)


# ----------------------------------------------------------------------------- J2GS geometry
def test_j2gs_surface_points_lie_on_the_sphere():
    R = 0.04
    g = sphere_gaussians(R)
    spacing = float(g.scales[0, 0])
    rep = get_representation("j2gs", n_anchors=8, size=8, fov_deg=8.0, weight_sigma=0.0)
    J = window_near([0.0, 0.0, 0.06], F=2, spread=0.005)  # outside, above the north pole
    ctx = rep.context(J, g, generator=gen(0))
    assert float(ctx.hit_frac.mean()) > 0.9
    pts = ctx.points[ctx.hit]
    assert float((pts.norm(dim=-1) - R).abs().max()) < 0.25 * spacing
    # Eq. 8: D = mean pixel ‖R‖ (zeros counted), brute force on one (f, k, i)
    x = rep.encode(J, ctx)
    f, k, i = 1, 4, 3
    Rpix = torch.where(ctx.hit[f, k, i, :, None], J[f, k] - ctx.points[f, k, i], 0.0)
    assert math.isclose(float(x[f, k, i, 3]) * rep.scale, float(Rpix.norm(dim=-1).mean()), rel_tol=1e-5)


def test_j2gs_distance_jumps_when_the_joint_goes_inside():
    """Fig. 4 on as-if-trained Gaussians: D is smooth outside, jumps inside the object."""
    from gshoi.gaussians.synthetic import synthetic_object_gaussians

    R = 0.04
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=R)
    g = synthetic_object_gaussians(mesh, seed=0)
    rep = get_representation("j2gs", n_anchors=1, size=16, fov_deg=4.0)
    rng = np.random.default_rng(0)
    s = np.arange(-6.0, 6.01, 0.25) * 1e-3  # walk along the normal, 0.25 mm steps
    step_out, step_in = [], []
    for _ in range(5):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        p = R * n
        d = np.linalg.norm(g.means.numpy() - p, axis=1)
        a = int(rng.choice(np.flatnonzero((d > 0.015) & (d < 0.025))))
        J = torch.as_tensor(p + s[:, None] * n, dtype=torch.float32)[:, None].expand(len(s), 21, 3)
        ctx = rep.context(J, g, anchor_idx=torch.tensor([a]))
        D = rep.encode(J, ctx)[:, 0, 0, 3].numpy() * rep.scale * 1e3  # mm
        eucl = np.linalg.norm(J[:, 0].numpy() - g.means[a].numpy(), axis=1) * 1e3
        out, inside = s > 0.5e-3, s < -0.5e-3
        step_out.append(np.abs(np.diff(D[out])).max())
        step_in.append(np.abs(np.diff(D[inside])).max())
        assert np.all(D[s > 4e-3] <= eucl[s > 4e-3] + 1.0)  # and bounded by the Euclidean distance
    # Outside, depth lands on the surface and D changes smoothly; inside, the camera sees the
    # scattered interior Gaussians and D jumps by millimetres between 0.25 mm steps.
    assert np.median(step_in) > 2 * np.median(step_out), (step_in, step_out)
    assert np.median(step_in) > 3.0


# ----------------------------------------------------------------------------- cache
def _tiny_dataset(root):
    from gshoi.data.dataset import DatasetWriter
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.synthetic import synthetic_object_gaussians

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    g = synthetic_object_gaussians(mesh, n_surface=800, n_interior=100, seed=0)
    w = DatasetWriter(root, preset="test")
    w.add_object("ball", mesh, g, split="train")
    rng = np.random.default_rng(0)
    for s, F in (("s0", 12), ("s1", 15)):
        kp = np.array([0.05, 0.0, 0.0]) + 0.01 * rng.normal(size=(F, 21, 3))
        z = np.zeros((F, 3))
        tr = PoseTrack(z, np.zeros((F, 15, 3)), z, np.zeros(21), kp, object_id="ball")
        w.add_sequence(s, "ball", tr)
    w.write_manifest()


def test_window_starts():
    assert window_starts(40, 10, 5) == [0, 5, 10, 15, 20, 25, 30]
    assert window_starts(12, 10, 5) == [0, 2]
    assert window_starts(9, 10, 5) == []


def test_cache_build_reuse_and_rebuild(tmp_path):
    from gshoi.reprs import build_cache

    _tiny_dataset(tmp_path)
    rep = get_representation("j2gs", n_anchors=4, size=4)
    out = build_cache(tmp_path, "train", rep, window=10, stride=5, draws=2, seed=0, progress=False)
    n = (len(window_starts(12, 10, 5)) + len(window_starts(15, 10, 5))) * 2
    assert out["x"].shape == (n, 10, 21, 4, 5) and out["x"].dtype == torch.float32
    files = list((tmp_path / "cache").glob("*.safetensors"))
    assert len(files) == 1 and files[0].with_suffix(".json").is_file()
    # the cached x is what encode gives for the stored window and anchors
    ctx = rep.context(out["joints"][1], None or _gauss(tmp_path), anchor_idx=out["anchor_idx"][1])
    assert torch.allclose(rep.encode(out["joints"][1], ctx), out["x"][1], atol=1e-6)
    assert not torch.equal(out["anchor_idx"][0], out["anchor_idx"][1])  # two draws differ
    mtime = files[0].stat().st_mtime_ns
    again = build_cache(tmp_path, "train", rep, window=10, stride=5, draws=2, seed=0, progress=False)
    assert files[0].stat().st_mtime_ns == mtime and torch.equal(again["x"], out["x"])
    other = build_cache(tmp_path, "train", rep, window=10, stride=5, draws=1, seed=0, progress=False)
    assert other["x"].shape[0] == n // 2
    assert len(list((tmp_path / "cache").glob("*.safetensors"))) == 2
    # a corrupted sidecar forces a rebuild of that cache
    files[0].with_suffix(".json").write_text("{}")
    build_cache(tmp_path, "train", rep, window=10, stride=5, draws=2, seed=0, progress=False)
    assert os.stat(files[0]).st_mtime_ns != mtime


def _gauss(root):
    from gshoi.data.dataset import Dataset

    return Dataset.open(root).object_gaussians("ball")
