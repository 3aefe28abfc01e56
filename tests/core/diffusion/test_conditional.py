"""The conditional joint-space denoiser (issue 15): no correction at initialisation, exact with
an oracle, learns a known corruption, keeps the best validation checkpoint and stops early; the
causal variant never looks ahead."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from gshoi.diffusion.checkpoint import load_checkpoint
from gshoi.diffusion.config import ModelConfig, TrainConfig
from gshoi.diffusion.model import DenoiserNet
from gshoi.diffusion.schedule import GaussianDiffusion
from gshoi.diffusion.train import train_diffusion
from gshoi.errors import GshoiError, ShapeError

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

TINY = dict(frames=4, joints=21, anchors=3, channels=4, width=32, layers=1, heads=2, ff=32, anchor_width=8)


class X0Oracle:
    """A conditional model that knows the clean x0: returns it whatever it is given."""

    conditional = True

    def __init__(self, x0):
        self.x0 = x0

    def __call__(self, x, t, cond):
        assert cond.shape[:3] == x.shape[:3] == self.x0.shape[:3] and x.shape[3] == 3
        return self.x0


def _pairs(n: int, seed: int = 0):
    """Anchor-offset features of noisy joints and the corrections back to the clean joints, for a
    corruption that can be learnt: a fixed shift per joint (like a finger's flexion bias) plus a
    little noise. Three fixed anchors, C = 4 (offset / 0.05 m and a fourth, constant channel)."""
    g = torch.Generator().manual_seed(seed)
    clean = 0.02 * torch.randn(n, 1, 21, 3, generator=g) + 0.002 * torch.randn(n, 4, 21, 3, generator=g)
    bias = 0.01 * torch.randn(1, 1, 21, 3, generator=torch.Generator().manual_seed(99))
    noisy = clean + bias + 0.001 * torch.randn(n, 4, 21, 3, generator=g)
    anchors = torch.tensor([[0.03, 0, 0], [0, 0.03, 0], [0, 0, 0.03]])
    off = (noisy[:, :, :, None] - anchors) / 0.05  # [n, 4, 21, 3, 3]
    cond = torch.cat([off, torch.ones(*off.shape[:-1], 1)], dim=-1)
    return {"x": clean - noisy, "cond": cond}


def test_untrained_conditional_net_corrects_nothing():
    net = DenoiserNet(ModelConfig(**TINY, conditional=True)).eval()
    g = torch.Generator().manual_seed(0)
    x, c = torch.randn(2, 4, 21, 3, generator=g), torch.randn(2, 4, 21, 3, 4, generator=g)
    assert torch.equal(net(x, torch.tensor([5, 900]), c), torch.zeros(2, 4, 21, 3))
    with pytest.raises(ShapeError, match="cond"):
        net(x, torch.tensor([5, 900]))
    with pytest.raises(ShapeError, match=r"joint corrections"):
        net(c, torch.tensor([5, 900]), c)
    with pytest.raises(ShapeError, match="unconditional"):
        DenoiserNet(ModelConfig(**TINY))(c, torch.tensor([5, 900]), c)
    with pytest.raises(ValueError, match="causal needs conditional"):
        ModelConfig(**TINY, causal=True)


def test_causal_net_output_at_a_frame_ignores_later_frames():
    net = _random_out(DenoiserNet(ModelConfig(**TINY, conditional=True, causal=True)).eval())
    full = DenoiserNet(ModelConfig(**TINY, conditional=True)).eval()
    full.load_state_dict(net.state_dict())
    g = torch.Generator().manual_seed(3)
    x, c = torch.randn(1, 4, 21, 3, generator=g), torch.randn(1, 4, 21, 3, 4, generator=g)
    x2, c2 = x.clone(), c.clone()
    x2[:, 2:] += 1.0
    c2[:, 2:] -= 1.0  # change frames 2 and 3 only
    t = torch.tensor([300])
    a, b = net(x, t, c), net(x2, t, c2)
    torch.testing.assert_close(a[:, :2], b[:, :2])  # frames 0-1 do not see the change
    assert not torch.allclose(a[:, 2:], b[:, 2:])
    assert not torch.allclose(full(x, t, c)[:, :2], full(x2, t, c2)[:, :2])  # without the mask they would


def _random_out(net):
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        net.res_out.weight.copy_(0.1 * torch.randn(net.res_out.weight.shape, generator=g))
    return net


@pytest.mark.parametrize(("sampler", "t0", "steps"), [("ddim", 300, 10), ("ddim", 999, 1), ("ddpm", 40, 0)])
def test_sampling_with_an_x0_oracle_returns_x0(sampler, t0, steps):
    g = torch.Generator().manual_seed(1)
    delta = torch.randn(2, 4, 21, 3, generator=g, dtype=torch.float64)
    cond = torch.randn(2, 4, 21, 3, 4, generator=g, dtype=torch.float64)
    oracle = X0Oracle(delta)
    oracle.normalize = oracle.denormalize_residual = lambda v: v
    out = GaussianDiffusion().denoise(oracle, cond, t0=t0, sampler=sampler, steps=max(steps, 1), generator=g)
    torch.testing.assert_close(out, delta, atol=1e-6, rtol=1e-6)


def test_conditional_loss_is_the_joint_space_error():
    d, p = GaussianDiffusion(), _pairs(3)
    net = DenoiserNet(ModelConfig(**TINY, conditional=True))
    net.set_residual_scale(0.01)
    g = torch.Generator().manual_seed(2)
    for target, expect in ((torch.zeros_like(p["x"]), p["x"] / 0.01), (p["x"], None)):
        oracle = X0Oracle(net.normalize_residual(target))
        oracle.normalize, oracle.normalize_residual = net.normalize, net.normalize_residual
        per = d.loss(oracle, p["x"], g, cond=p["cond"], reduce=False)
        want = torch.zeros(3) if expect is None else (expect**2).flatten(1).mean(1)
        torch.testing.assert_close(per, want, rtol=1e-5, atol=1e-9)
    with pytest.raises(GshoiError, match="cond"):
        d.loss(net, p["x"], g)


def test_conditional_training_learns_the_corruption_and_stops_early(tmp_path):
    train, val = _pairs(64, 3), _pairs(16, 4)
    cfg = TrainConfig(steps=4000, batch=16, lr=3e-3, warmup=10, val_every=50, val_windows=16, ckpt_every=4000,
                      log_every=50, threads=1, ema_decay=0.9, val_timesteps=3, val_t0=200, val_steps=2,
                      patience=3)  # fmt: skip
    s = train_diffusion(train, val, cfg, tmp_path / "c", model_cfg=ModelConfig(**TINY, conditional=True),
                        repr_config={"name": "test"}, progress=False)  # fmt: skip
    best = s["best"]
    # the input's error is the shift; the network removes most of it
    assert best["val_mpjpe_mm"] < 0.5 * best["val_input_mm"], best
    assert s["early_stop_step"] is not None and s["step"] < 4000, s
    logs = [json.loads(line) for line in (tmp_path / "c" / "log.jsonl").read_text().splitlines()]
    vals = [r["val_mpjpe_mm"] for r in logs if "val_mpjpe_mm" in r]
    assert min(vals[-3:]) >= min(vals[:-3])  # it stopped because the last three did not improve
    model, cfg_json = load_checkpoint(tmp_path / "c" / "best")
    assert model.conditional and cfg_json["step"] == best["step"]
    assert cfg_json["val"]["val_mpjpe_mm"] == pytest.approx(best["val_mpjpe_mm"])


def test_pairs_and_networks_must_match(tmp_path):
    p = _pairs(4)
    cfg = TrainConfig(steps=1, batch=2, val_every=1, threads=1)
    with pytest.raises(GshoiError, match="conditional network is trained on pairs"):
        train_diffusion(p["x"], None, cfg, tmp_path / "a", model_cfg=ModelConfig(**TINY, conditional=True),
                        repr_config={"name": "t"}, progress=False)  # fmt: skip
    with pytest.raises(GshoiError, match="pairs need a conditional network"):
        train_diffusion(p, None, cfg, tmp_path / "b", model_cfg=ModelConfig(**TINY),
                        repr_config={"name": "t"}, progress=False)  # fmt: skip


def test_cli_trains_the_conditional_denoiser_on_pairs_and_the_denoiser_runs_it(tmp_path, hand):
    from helpers import tiny_hand_dataset

    from gshoi.cli.main import build_parser
    from gshoi.data.dataset import Dataset
    from gshoi.denoiser import DenoiseConfig, Denoiser

    data, out = tmp_path / "ds", tmp_path / "ck"
    tiny_hand_dataset(data, hand)
    argv = ["train", "--data", str(data), "--repr", "anchor", "--noise", "tracker", "--corruptions", "2",
            "--window", "8", "--stride", "6", "--steps", "6", "--batch", "4", "--val-every", "3",
            "--ckpt-every", "6", "--val-t0", "999", "--val-steps", "1", "--val-fraction", "0.25",
            "--width", "32", "--layers", "1", "--heads", "2", "--ff", "32", "--anchor-width", "8",
            "--causal", "--no-progress", "--out", str(out)]  # fmt: skip
    args = build_parser().parse_args(argv)
    assert args.func(args) == 0
    model, cfg = load_checkpoint(out)
    assert model.conditional and model.causal and cfg["inference"] == {"t0": 999, "steps": 1}
    assert cfg["representation"]["pairs"]["noise"] == ["tracker"]
    assert len(cfg["representation"]["pairs"]["val_sequences"]) == 1
    assert (out / "best" / "model.safetensors").is_file()  # patience on by default for pairs
    ds = Dataset.open(data)
    den = Denoiser(out, config=DenoiseConfig(window=8, stride=4, gdp="off"))
    assert (den.t0, den.steps) == (999, 1)
    track = ds.load_track("s0", "gt")
    res = den(track, ds.object_gaussians("ball0"))
    assert res.joints.shape == (14, 21, 3) and np.isfinite(res.joints).all()


def test_init_starts_from_a_checkpoints_weights_and_refuses_another_network(tmp_path):
    train, val = _pairs(32, 3), _pairs(8, 4)
    base = dict(batch=8, warmup=1, val_every=5, val_windows=8, log_every=5, threads=1, val_timesteps=2,
                val_t0=999, val_steps=1)  # fmt: skip
    mc = ModelConfig(**TINY, conditional=True)
    kw = dict(model_cfg=mc, repr_config={"name": "test"}, progress=False)
    train_diffusion(train, val, TrainConfig(steps=40, lr=3e-3, ckpt_every=40, **base), tmp_path / "a", **kw)
    first, _ = load_checkpoint(tmp_path / "a")
    # lr so small that the fine-tuned weights stay where they started, to float precision
    s = train_diffusion(train, val, TrainConfig(steps=1, lr=1e-12, ckpt_every=1, init=str(tmp_path / "a"),
                                                **base), tmp_path / "b", **kw)  # fmt: skip
    tuned, cfg = load_checkpoint(tmp_path / "b")
    assert cfg["train"]["init"] == str(tmp_path / "a") and s["step"] == 1
    for (k, v), w in zip(first.state_dict().items(), tuned.state_dict().values(), strict=True):
        torch.testing.assert_close(w, v, rtol=1e-5, atol=1e-6, msg=k)
    fresh = DenoiserNet(mc)
    pairs = zip(fresh.state_dict().values(), first.state_dict().values(), strict=True)
    assert any(not torch.allclose(a, b) for a, b in pairs)  # the 40 steps did move the weights
    other = ModelConfig(**{**TINY, "width": 16}, conditional=True)
    with pytest.raises(GshoiError, match="different network"):
        cfg = TrainConfig(steps=1, ckpt_every=1, init=str(tmp_path / "a"), **base)
        train_diffusion(
            train, val, cfg, tmp_path / "c", model_cfg=other, repr_config={"name": "t"}, progress=False
        )


def test_cli_init_must_name_a_checkpoint(tmp_path):
    from gshoi.cli.main import build_parser

    (tmp_path / "empty").mkdir()
    args = build_parser().parse_args(["train", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                                      "--init", str(tmp_path / "empty")])  # fmt: skip
    with pytest.raises(GshoiError, match="not a checkpoint directory"):
        args.func(args)
