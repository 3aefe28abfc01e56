"""Tests for object Gaussians fitted to a mesh (gshoi.gaussians.object_fit, gshoi object fit)."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import torch
import trimesh

from gshoi.cli.object import register
from gshoi.data.object_spec import load_object_mesh
from gshoi.data.shapes import make_shape
from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.gaussians.object_fit import (
    FitConfig,
    _relocate,
    fibonacci_sphere,
    fit_object_gaussians,
    render_mesh_views,
    rig,
)
from gshoi.gaussians.ply import read_ply


@pytest.fixture(scope="module")
def sphere_fit():
    mesh = make_shape("sphere")
    cfg = FitConfig(heldout=4)
    g, stats = fit_object_gaussians(
        mesh, num_gaussians=300, views=12, iters=40, image_size=32, seed=1, progress=False, config=cfg
    )
    return mesh, g, stats


def test_fibonacci_sphere_is_unit_and_balanced():
    d = fibonacci_sphere(200, np.random.default_rng(0))
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert np.linalg.norm(d.mean(0)) < 0.02
    assert not np.allclose(d, fibonacci_sphere(200))  # the rng rotates the lattice


def test_ground_truth_views_match_the_analytic_sphere():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.04)
    mesh.visual.vertex_colors = np.tile([200, 100, 50, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    cams = rig(np.zeros(3), 0.04, fibonacci_sphere(2, np.random.default_rng(3)), fov_deg=40.0, size=48)
    gt = render_mesh_views(mesh, cams, supersample=2)
    o, d = (t.double() for t in cams.pixel_rays())
    b = (o[:, None, None] * d).sum(-1)
    a2 = (d * d).sum(-1)
    disc = b * b - a2 * ((o * o).sum(-1)[:, None, None] - 0.04**2)
    lam = (-b - disc.clamp_min(0).sqrt()) / a2
    inside = gt["alpha"] > 0.999
    miss = torch.sqrt((o * o).sum(-1)[:, None, None] - b * b / a2)  # ray's closest approach
    front = miss < 0.036  # off the limb, where the 2×2 sub-sample depths are nearly affine
    assert (gt["depth"].double() - lam)[front].abs().max() < 2e-4  # facets sit < 0.1 mm inside
    assert bool((gt["alpha"][miss > 0.0415] == 0).all()) and bool((gt["alpha"][miss < 0.0385] == 1).all())
    # Coverage-weighted area matches the projected disc's (π r² in pixels) within 2%.
    f = float(cams.Ks[0, 0, 0])
    dist = float(cams.centers[0].norm())
    r_px = f * 0.04 / math.sqrt(dist**2 - 0.04**2)
    assert float(gt["alpha"][0].sum()) == pytest.approx(math.pi * r_px**2, rel=0.02)
    colour = gt["rgb"][inside] / gt["alpha"][inside][:, None]
    assert torch.allclose(colour, torch.tensor([200, 100, 50]) / 255.0, atol=1e-5)


def test_fit_improves_heldout_views_and_scatters_centres(sphere_fit):
    mesh, g, stats = sphere_fit
    assert g.num == 300 and stats["count"] == 300
    g.validate()
    before, after = stats["heldout_init"], stats["heldout"]
    assert after["psnr_db"] > before["psnr_db"] + 3.0
    assert after["alpha_mae"] < 0.8 * before["alpha_mae"]
    assert after["depth_err_mm_median"] < before["depth_err_mm_median"]
    sdf = stats["centre_sdf_mm"]
    spacing_mm = math.sqrt(mesh.area / 300) * 1e3  # ~7.7 mm
    assert abs(sdf["p50"]) < 0.5 * spacing_mm  # centred near the surface ...
    assert sdf["p95"] - sdf["p5"] > 0.5 and sdf["p5"] < 0 < sdf["p95"]  # ... scattered around it
    # Not snapped to vertices: the nearest vertex is usually farther than 0.1 mm.
    dist = np.linalg.norm(g.means.numpy()[:, None] - np.asarray(mesh.vertices)[None], axis=-1).min(1)
    assert np.median(dist) > 1e-4
    assert stats["time_s"] > 0 and json.dumps(stats)


def test_fit_is_deterministic_for_a_seed():
    mesh = make_shape("box")
    kw = dict(
        num_gaussians=80, views=4, iters=3, image_size=16, seed=7, progress=False, config=FitConfig(heldout=2)
    )
    g1, _ = fit_object_gaussians(mesh, **kw)
    g2, _ = fit_object_gaussians(mesh, **kw)
    assert torch.equal(g1.means, g2.means) and torch.equal(g1.sh, g2.sh)


def test_regularisers_do_what_they_say():
    """The opacity term makes surfels more opaque; the distortion term concentrates each pixel's
    weight in depth (mean reference distortion over the held-out rig drops)."""
    from gshoi.render.reference import rasterize_gaussians

    mesh = make_shape("sphere")
    kw = dict(num_gaussians=300, views=12, iters=80, image_size=32, seed=1, progress=False)
    settings = {"plain": {}, "opacity": {"opacity_weight": 2.0}, "distortion": {"distortion_weight": 100.0}}
    runs = {
        k: fit_object_gaussians(mesh, **kw, config=FitConfig(heldout=4, **v)) for k, v in settings.items()
    }
    assert runs["opacity"][1]["opacity_mean"] > runs["plain"][1]["opacity_mean"] + 0.05
    V = np.asarray(mesh.vertices)
    c = 0.5 * (V.min(0) + V.max(0))
    cams = rig(c, float(np.linalg.norm(V - c, axis=1).max()), fibonacci_sphere(6), fov_deg=40.0, size=32)
    dist = {k: float(rasterize_gaussians(g, cams).distortion.mean()) for k, (g, _) in runs.items()}
    assert dist["distortion"] < 0.75 * dist["plain"], dist


def test_relocate_moves_dead_surfels_onto_live_ones():
    gen = torch.Generator().manual_seed(0)
    n = 20
    params = {
        "means": torch.randn(n, 3, generator=gen),
        "quats": torch.nn.functional.normalize(torch.randn(n, 4, generator=gen), dim=-1),
        "log_scales": torch.full((n, 2), math.log(0.01)),
        "opacity_logits": torch.full((n,), 2.0),
        "color_logits": torch.randn(n, 3, generator=gen),
    }
    params["opacity_logits"][:5] = -10.0  # dead
    for v in params.values():
        v.requires_grad_(True)
    opt = torch.optim.Adam([{"params": [v]} for v in params.values()])
    sum(v.sum() for v in params.values()).backward()
    opt.step()
    moved = _relocate(params, opt, gen)
    assert moved == 5
    o = torch.sigmoid(params["opacity_logits"]).detach()
    assert bool((o > 0.005).all())
    # Each dead slot copies a live surfel's colour and sits near it (within a few scales).
    live_cols = params["color_logits"][5:].detach()
    for i in range(5):
        j = int((live_cols - params["color_logits"][i].detach()).abs().sum(1).argmin())
        assert torch.equal(params["color_logits"][i], params["color_logits"][5 + j])
        assert float((params["means"][i] - params["means"][5 + j]).detach().norm()) < 0.1
        assert float(o[i]) == pytest.approx(float(o[5 + j]))  # the pair shares the split opacity
    st = opt.state[params["means"]]
    assert bool((st["exp_avg"][:5] == 0).all())


def _run_cli(argv):
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="cmd", required=True))
    args = ap.parse_args(argv)
    return args.func(args)


def test_cli_writes_ply_preview_and_json(tmp_path, capsys):
    out, png = tmp_path / "obj.ply", tmp_path / "obj.png"
    argv = ["object", "fit", "shape:box", "--out", str(out), "--gaussians", "120", "--views", "4"]
    argv += ["--iters", "2", "--size", "16", "--preview", str(png), "--quiet", "--threads", "1"]
    assert _run_cli(argv) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["count"] == 120 and stats["out"] == str(out)
    g = read_ply(out)
    assert g.num == 120 and g.sh_degree == 0
    from PIL import Image

    im = np.asarray(Image.open(png))
    assert im.shape[0] > 100 and im.shape[1] == 4 * im.shape[0] and im.std() > 5


def test_load_object_mesh_errors_and_files(tmp_path):
    with pytest.raises(MissingFileError):
        load_object_mesh(str(tmp_path / "nope.obj"))
    with pytest.raises(GshoiError, match="unknown shape"):
        load_object_mesh("shape:teapot")
    bad = tmp_path / "bad.stl"
    bad.write_text("this is not a mesh")
    with pytest.raises(FileFormatError):
        load_object_mesh(str(bad))
    path = tmp_path / "box.ply"
    make_shape("box").export(path)
    m = load_object_mesh(str(path))
    assert len(m.faces) == len(make_shape("box").faces)
    assert load_object_mesh("shape:torus").is_watertight


@pytest.mark.slow
def test_mug_fit_with_a_handle():
    # The mug at the full surfel budget, with fewer steps at 64 px (~40 s on one core); the
    # full-settings run (96 px, 300 steps) is reported in docs/rendering.md.
    mesh = make_shape("mug")
    g, stats = fit_object_gaussians(mesh, num_gaussians=5000, iters=120, image_size=64, progress=False)
    assert g.num == 5000
    assert stats["heldout"]["psnr_db"] > stats["heldout_init"]["psnr_db"] + 10.0
    assert stats["heldout"]["psnr_db"] > 28.0
    assert stats["depth_err_mm_median"] < 1.5
    sdf = stats["centre_sdf_mm"]
    assert abs(sdf["p50"]) < 2.5 and sdf["p95"] - sdf["p5"] > 0.5
