"""gshoi.online.OnlineDenoiser: frame-by-frame, causal, equal to the network run on the window
of past frames from the same noise; clear errors for bad frames and unconditional checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from gshoi.diffusion.checkpoint import load_checkpoint, save_checkpoint
from gshoi.diffusion.config import ModelConfig
from gshoi.diffusion.model import DenoiserNet
from gshoi.errors import GshoiError, ShapeError
from gshoi.online import OnlineDenoiser
from gshoi.reprs import get_representation

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

W = 4
TINY = dict(frames=W, anchors=5, channels=4, width=32, layers=1, heads=2, ff=32, anchor_width=8)


def _checkpoint(path, causal=True):
    net = DenoiserNet(ModelConfig(**TINY, conditional=True, causal=causal))
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # an untrained net corrects nothing; give it a random head
        net.res_out.weight.copy_(0.2 * torch.randn(net.res_out.weight.shape, generator=g))
    net.set_residual_scale(0.01)
    rep = get_representation("anchor", n_anchors=5)
    cfg = {"model": net.cfg.to_dict(), "representation": {"name": "anchor", "config": rep.config},
           "diffusion": {"T": 1000}, "inference": {"t0": 999, "steps": 1}}  # fmt: skip
    save_checkpoint(path, net, config=cfg, step=1)
    return path


@pytest.fixture(scope="module")
def ball():
    from gshoi.gaussians.synthetic import synthetic_object_gaussians

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    return synthetic_object_gaussians(mesh, n_surface=500, n_interior=0, seed=0)


def _track(F=9, seed=0):
    rng = np.random.default_rng(seed)
    return np.array([0.06, 0.0, 0.0]) + 0.01 * rng.normal(size=(F, 21, 3))


@pytest.mark.parametrize("causal", [True, False])
def test_each_frame_is_the_network_on_its_past_window(tmp_path, ball, causal):
    live = OnlineDenoiser(ball, _checkpoint(tmp_path / "c", causal=causal), reselect_every=1)
    kp = _track()
    out = live.run(kp)
    assert out.shape == kp.shape and live.frames_done == len(kp)
    assert np.abs(out - kp).max() > 1e-4  # it does correct
    for f in (0, 2, 5, 8):
        window = kp[max(0, f - W + 1) : f + 1]
        window = np.concatenate(
            [np.repeat(window[:1], W - len(window), 0), window]
        )  # start: first frame repeated
        J = torch.as_tensor(window, dtype=torch.float32)
        live.reset()
        for g in kp[: f + 1]:
            got = live.step(g)
        ctx = live.repr.context(J, live.gaussians, anchor_idx=live._anchors)
        x = live.repr.encode(J, ctx)[None]
        delta = live.diffusion.denoise(
            live.model, x, t0=999, steps=1, generator=torch.Generator().manual_seed(0)
        )  # the same starting noise for every frame
        np.testing.assert_allclose(got, (J[-1] + delta[0, -1]).double().numpy(), atol=1e-6)
        # causal: what comes after frame f does not change frame f
        np.testing.assert_allclose(out[f], got, atol=1e-6)


def test_bad_frames_and_checkpoints_are_refused(tmp_path, ball):
    live = OnlineDenoiser(ball, _checkpoint(tmp_path / "c"))
    bad = _track(1)[0]
    bad[3, 1] = np.nan
    with pytest.raises(GshoiError, match="NaN"):
        live.step(bad)
    with pytest.raises(ShapeError, match=r"\[21, 3\]"):
        live.step(np.zeros((20, 3)))
    live.step(_track(1)[0])  # still usable after a refused frame
    prior = DenoiserNet(ModelConfig(**TINY))
    cfg = {"model": prior.cfg.to_dict(), "representation": {"name": "anchor", "config": live.repr.config},
           "diffusion": {"T": 1000}}  # fmt: skip
    save_checkpoint(tmp_path / "prior", prior, config=cfg, step=1)
    with pytest.raises(GshoiError, match="unconditional prior"):
        OnlineDenoiser(ball, tmp_path / "prior")


def test_timed_frames_are_resampled_at_the_model_rate(tmp_path, ball):
    live = OnlineDenoiser(ball, _checkpoint(tmp_path / "c"), fps=30.0)
    kp = _track(8, seed=1)
    plain = live.run(kp)
    live.reset()
    timed = np.stack([live.step(f, t=2.0 + i / 30.0) for i, f in enumerate(kp)])
    np.testing.assert_allclose(timed, plain, atol=1e-6)  # frames at the model's rate: the same windows
    live.reset()
    for i in range(7):  # a 60 Hz tracker: the window takes every other frame, interpolating between
        last = live._window_at(i / 60.0, torch.as_tensor(kp[i], dtype=torch.float32))
    torch.testing.assert_close(last[-1], torch.as_tensor(kp[6], dtype=torch.float32))
    torch.testing.assert_close(last[-2], torch.as_tensor(kp[4], dtype=torch.float32))
    torch.testing.assert_close(last[0], torch.as_tensor(kp[0], dtype=torch.float32))  # before the first: held
    mid = live._window_at(6.5 / 60.0, torch.as_tensor(kp[7], dtype=torch.float32))
    torch.testing.assert_close(mid[-2], torch.as_tensor((kp[4] + kp[5]) / 2, dtype=torch.float32))
    with pytest.raises(GshoiError, match="increase"):
        live.step(kp[0], t=0.0)


@pytest.mark.parametrize(
    "name", ["j2gs", "anchor", "anchor_causal", "j2gs_prior", "anchor_prior", "anchor_v2"]
)
def test_every_shipped_checkpoint_loads_and_is_what_it_says(name, ball):
    from gshoi.denoiser import SHIPPED, Denoiser, shipped_checkpoint

    assert name in SHIPPED
    net, cfg = load_checkpoint(shipped_checkpoint(name))
    assert net.conditional == (not name.endswith("_prior")) and net.causal == (name == "anchor_causal")
    assert cfg["representation"]["name"] == name.split("_")[0]
    assert (shipped_checkpoint(name) / "model.safetensors").stat().st_size < 20 << 20  # ≤ 20 MB each
    if name == "anchor_v2":  # trained on benchmark v2 with both noise models (README, docs/denoise.md)
        pairs = cfg["representation"]["pairs"]
        # fine-tuned with one clean copy in five (the clean round trip) from the 14,000-step run
        assert pairs["noise"] == ["paper", "tracker", "paper", "tracker", "clean"]
        assert len(pairs["train_sequences"]) == 598 and cfg["train"]["init"]
    if name.startswith("anchor") and net.conditional:  # the cheap representation: run end to end
        out = OnlineDenoiser(ball, f"shipped:{name}").run(_track(3))
        assert out.shape == (3, 21, 3) and np.isfinite(out).all()
    if name == "anchor":
        from gshoi.data.track import PoseTrack
        from gshoi.denoiser_config import DenoiseConfig

        den = Denoiser(f"shipped:{name}", config=DenoiseConfig(gdp="off", fit_iterations=3))
        assert den.conditional and (den.t0, den.steps) == (999, 1)
        kp = _track(10, seed=3)
        z = np.zeros((10, 3))
        track = PoseTrack(z, np.zeros((10, 15, 3)), z, np.zeros(21), kp)
        res = den(track, ball)
        assert np.isfinite(res.joints).all() and np.abs(res.joints - kp).max() > 1e-4


def test_the_online_default_is_the_v2_checkpoint_with_its_own_gain(ball):
    from gshoi.denoiser import shipped_checkpoint
    from gshoi.online import ONLINE_DEFAULT

    live = OnlineDenoiser(ball)
    assert ONLINE_DEFAULT == "anchor_v2" and live.checkpoint == shipped_checkpoint("anchor_v2")
    assert live.gain == 1.0  # its inference.online_gain (bench/online_gain.py on its validation tracks)
    assert OnlineDenoiser(ball, "shipped:anchor").gain == 0.6


def test_the_gain_scales_the_correction(tmp_path, ball):
    ck = _checkpoint(tmp_path / "c")
    kp = _track(5, seed=4)
    full = OnlineDenoiser(ball, ck, gain=1.0).run(kp)
    np.testing.assert_allclose(OnlineDenoiser(ball, ck, gain=0.0).run(kp), kp, atol=1e-6)  # the input
    half = OnlineDenoiser(ball, ck, gain=0.5).run(kp)
    np.testing.assert_allclose(half, kp + 0.5 * (full - kp), atol=1e-6)
    assert OnlineDenoiser(ball, ck).gain == 1.0  # no online_gain in this checkpoint's config
    with pytest.raises(GshoiError, match="gain"):
        OnlineDenoiser(ball, ck, gain=-0.1)


def test_the_window_denoisers_gain_scales_its_correction(ball):
    from gshoi.data.track import PoseTrack
    from gshoi.denoiser import Denoiser
    from gshoi.denoiser_config import DenoiseConfig

    den = Denoiser("shipped:anchor", config=DenoiseConfig(gdp="off", fit_iterations=2))
    assert den.gain == 0.7  # the checkpoint's inference.gain (bench/online_gain.py --window)
    kp = _track(10, seed=5)
    z = np.zeros((10, 3))
    track = PoseTrack(z, np.zeros((10, 15, 3)), z, np.zeros(21), kp)
    full = den.with_config(gain=1.0)(track, ball).joints
    np.testing.assert_allclose(den(track, ball).joints, kp + 0.7 * (full - kp), atol=1e-5)
    half = den.with_config(gain=0.5)(track, ball).joints
    np.testing.assert_allclose(half, kp + 0.5 * (full - kp), atol=1e-5)
    np.testing.assert_allclose(den.with_config(gain=0.0)(track, ball).joints, kp, atol=1e-6)
    with pytest.raises(GshoiError, match="gain"):
        DenoiseConfig(gain=3.0)
