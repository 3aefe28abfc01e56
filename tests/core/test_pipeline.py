"""The Denoiser pipeline end to end on a tiny model: plumbing, windows, errors, the CLI."""

import numpy as np
import pytest
import torch

from gshoi.data.shapes import make_shape
from gshoi.data.track import PoseTrack
from gshoi.denoiser import DenoiseConfig, Denoiser
from gshoi.errors import GshoiError, MissingFileError
from gshoi.gaussians.ply import write_ply
from gshoi.gaussians.synthetic import synthetic_object_gaussians
from gshoi.hand import OpenHand, named_pose
from gshoi.reprs import window_starts


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A box, its Gaussians, a 12-frame track hovering over it and a tiny trained checkpoint."""
    from gshoi.diffusion import ModelConfig, TrainConfig, train_diffusion
    from gshoi.reprs import get_representation

    mesh = make_shape("box")
    g = synthetic_object_gaussians(mesh, n_surface=1500, n_interior=100, seed=0)
    hand = OpenHand()
    F = 12
    pose = named_pose(hand, "grasp").expand(F, 16, 3).clone()
    top = float(mesh.bounds[1, 2])
    trans = torch.tensor([[-0.03, 0.0, top + 0.03]]).repeat(F, 1)
    trans[:, 0] += torch.linspace(0, 0.01, F)
    track = PoseTrack.from_pose(hand, pose, trans, object_id="box")
    rep = get_representation("j2gs", n_anchors=6, size=4)
    gen = torch.Generator().manual_seed(0)
    kp = torch.as_tensor(track.keypoints)
    xs = []
    for s in (0, 2):
        ctx = rep.context(kp[s : s + 10], g, generator=gen)
        xs.append(rep.encode(kp[s : s + 10], ctx))
    x = torch.stack(xs)
    ckpt = tmp_path_factory.mktemp("ckpt")
    mc = ModelConfig(anchors=6, channels=rep.channels, width=32, layers=1, heads=2, ff=64, anchor_width=16)
    train_diffusion(x, None, TrainConfig(steps=3, batch=2, warmup=1, val_every=100, ckpt_every=100),
                    ckpt, model_cfg=mc, repr_config={"name": rep.name, "config": rep.config},
                    progress=False)  # fmt: skip
    return mesh, g, track, ckpt


def test_window_starts_cover_every_frame():
    for F in (1, 5, 10, 11, 23, 40):
        starts = window_starts(F, 10, 5, partial=True)
        covered = {f for s in starts for f in range(s, min(s + 10, F))}
        assert covered == set(range(F)) and starts[-1] == max(F - 10, 0)


def test_t0_zero_returns_the_input_joints(scene):
    """With t0 = 0 the chain removes (almost) nothing: the denoised joints are the input's."""
    _, g, track, ckpt = scene
    den = Denoiser(ckpt, config=DenoiseConfig(t0=0, steps=1, gdp="off", fit_iterations=5))
    joints, times = den.denoise_joints(torch.as_tensor(track.keypoints), g)
    err = (joints - torch.as_tensor(track.keypoints)).norm(dim=-1)
    assert joints.shape == (len(track), 21, 3) and float(err.max()) < 5e-3
    assert set(times) >= {"repr_s", "diffusion_s", "decode_s"}


def test_full_pipeline_with_gdp(scene):
    _, g, track, ckpt = scene
    den = Denoiser(ckpt, config=DenoiseConfig(steps=2, fit_iterations=5, gdp="fast"))
    res = den(track, g, seed=1)
    out = res.track
    assert len(out) == len(track) and out.object_id == "box" and np.isfinite(out.keypoints).all()
    assert {"fit_s", "gdp_s", "total_s"} <= set(res.timings)
    again = den(track, g, seed=1).track
    np.testing.assert_allclose(again.keypoints, out.keypoints, atol=1e-6)  # seeded


def test_fit_smoothness_metric_or_legacy(scene):
    """The default fit smooths a whole-hand (translation) jitter that the legacy weight leaves."""
    from gshoi.hand.fit import Smoothness

    _, _, track, ckpt = scene
    den = Denoiser(ckpt, config=DenoiseConfig(fit_iterations=10))
    legacy = den.with_config(fit_smoothness="legacy")
    assert den.smoothness() == Smoothness(30.0, 10.0, 10.0, order=2)
    assert legacy.smoothness() == Smoothness.legacy(0.3)
    gen = torch.Generator().manual_seed(0)
    kp = torch.as_tensor(track.keypoints).float()
    jittery = kp + 0.01 * torch.randn(len(track), 1, 3, generator=gen)  # the hand jumps ~1 cm a frame

    def jitter(t: PoseTrack) -> float:
        tr = np.asarray(t.trans)
        return float(np.linalg.norm(tr[2:] - 2 * tr[1:-1] + tr[:-2], axis=-1).mean())

    j_legacy = jitter(legacy.fit(jittery, track))
    assert j_legacy > 0.5 * 0.01 * np.sqrt(3 * 6)  # about the input's (σ √6 per axis)
    assert jitter(den.fit(jittery, track)) < 0.1 * j_legacy
    for bad in ({"fit_smoothness": "none"}, {"smooth_order": 3}, {"smooth_trans": -1.0}):
        with pytest.raises(GshoiError):
            DenoiseConfig(**bad)


def test_bad_inputs(scene, tmp_path):
    _, g, track, ckpt = scene
    den = Denoiser(ckpt, config=DenoiseConfig(steps=1, gdp="off", fit_iterations=2))
    far = PoseTrack.from_pose(OpenHand(), torch.zeros(3, 16, 3), torch.full((3, 3), 1.0))
    with pytest.raises(GshoiError, match="canonical frame"):
        den(far, g)
    bad = PoseTrack(track.global_orient.copy(), track.finger_pose, track.trans, track.shape, track.keypoints)
    bad.global_orient[0, 0] = np.nan
    with pytest.raises(GshoiError, match="NaN"):
        den(bad, g)
    with pytest.raises(MissingFileError):
        Denoiser(tmp_path / "nothing-here")
    with pytest.raises(GshoiError, match="representation"):
        Denoiser(ckpt, repr_name="anchor")
    with pytest.raises(GshoiError):
        DenoiseConfig(gdp="always")


def test_cli_one_track(scene, tmp_path):
    from gshoi.cli import main

    _, g, track, ckpt = scene
    obj = write_ply(g, tmp_path / "obj.ply")
    inp = track.save(tmp_path / "in.npz")
    out = tmp_path / "out.npz"
    args = ["denoise", "--object", str(obj), "--input", str(inp), "--output", str(out),
            "--checkpoint", str(ckpt), "--steps", "1", "--gdp", "off"]  # fmt: skip
    assert main(args) == 0
    assert len(PoseTrack.load(out)) == len(track)
    assert main(["denoise", "--input", str(inp), "--checkpoint", str(ckpt)]) == 2  # incomplete


def test_gdp_alone_keeps_non_penetrating_input(scene):
    """Without diffusion the input goes straight to GDP: an open hand above the box is unchanged,
    a grasp that closes into the box has its fingers re-posed (the hand push, which moves the
    wrist, off: tests/core/gdp/test_push.py has it)."""
    mesh, g, track, ckpt = scene
    hand = OpenHand()
    top = float(mesh.bounds[1, 2])
    trans = torch.tensor([[-0.03, 0.0, top + 0.05]]).repeat(4, 1)
    hover = PoseTrack.from_pose(hand, torch.zeros(4, 16, 3), trans)
    den = Denoiser(ckpt, config=DenoiseConfig(diffusion=False, gdp="fast", push=False))
    res = den(hover, g)
    np.testing.assert_array_equal(res.track.keypoints, hover.keypoints)
    assert res.gdp["fingers_fixed"] == 0
    res = den(track, g)
    changed = np.abs(res.track.keypoints - track.keypoints).max(-1) > 1e-6  # [F, 21]
    assert res.gdp["fingers_penetrating"] > 0 and changed.any()
    assert not changed[:, :5].any()  # wrist and palm keypoints stay: only finger flexion changes


def test_cli_dataset_split(scene, tmp_path):
    """Dataset mode writes the output and the pre-GDP track beside each sequence's gt/noisy."""
    from gshoi.cli import main
    from gshoi.data.dataset import Dataset, DatasetWriter

    mesh, g, track, ckpt = scene
    w = DatasetWriter(tmp_path / "d")
    w.add_object("box-0000", mesh, g, split="test")
    w.add_sequence("box-0000_g00", "box-0000", track, track)
    w.write_manifest()
    args = ["denoise", "--data", str(tmp_path / "d"), "--split", "test", "--name", "out",
            "--diffused-name", "pre", "--checkpoint", str(ckpt), "--steps", "1"]  # fmt: skip
    assert main(args) == 0
    ds = Dataset.open(tmp_path / "d")
    assert ds.has_track("box-0000_g00", "out") and ds.has_track("box-0000_g00", "pre")
    assert main(args[:-4] + ["--name", "gt", "--checkpoint", str(ckpt)]) == 1  # refuses to overwrite gt
