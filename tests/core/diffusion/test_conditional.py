"""The conditional x0 denoiser (issue 15): identity at initialisation, exact with an oracle,
learns a known corruption, keeps the best validation checkpoint and stops early."""

from __future__ import annotations

import json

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
        assert cond.shape == x.shape
        return self.x0


def _pairs(n: int, seed: int = 0):
    """Clean windows and a corruption shared by every anchor of a joint (as a misplaced joint does):
    a fixed bias (learnable) plus a little noise."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(n, 1, 21, 1, 4, generator=g).expand(n, 4, 21, 3, 4).contiguous()
    x = base + 0.1 * torch.randn(n, 4, 21, 3, 4, generator=g)
    shift = torch.zeros(n, 4, 21, 1, 4)
    shift[..., :3] = torch.tensor([0.8, -0.6, 0.4]) + 0.05 * torch.randn(n, 4, 21, 1, 3, generator=g)
    return {"x": x, "cond": x + shift, "weights": torch.full((n, 4, 21, 3), 1 / 3)}


def test_untrained_conditional_net_returns_its_condition():
    net = DenoiserNet(ModelConfig(**TINY, conditional=True)).eval()
    g = torch.Generator().manual_seed(0)
    x, c = torch.randn(2, 4, 21, 3, 4, generator=g), torch.randn(2, 4, 21, 3, 4, generator=g)
    torch.testing.assert_close(net(x, torch.tensor([5, 900]), c), c)
    with pytest.raises(ShapeError, match="cond"):
        net(x, torch.tensor([5, 900]))
    with pytest.raises(ShapeError, match="unconditional"):
        DenoiserNet(ModelConfig(**TINY))(x, torch.tensor([5, 900]), c)


@pytest.mark.parametrize(("sampler", "t0", "steps"), [("ddim", 300, 10), ("ddim", 999, 1), ("ddpm", 40, 0)])
def test_sampling_with_an_x0_oracle_returns_x0(sampler, t0, steps):
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(2, 4, 21, 3, 4, generator=g, dtype=torch.float64)
    noisy = x0 + torch.randn(x0.shape, generator=g, dtype=torch.float64)
    out = GaussianDiffusion().denoise(
        X0Oracle(x0), noisy, t0=t0, sampler=sampler, steps=max(steps, 1), generator=g
    )
    torch.testing.assert_close(out, x0, atol=1e-6, rtol=1e-6)


def test_conditional_loss_is_zero_for_the_oracle_and_counts_the_decoded_joint():
    d, p = GaussianDiffusion(), _pairs(3)
    g = torch.Generator().manual_seed(2)
    assert float(d.loss(X0Oracle(p["x"]), p["x"], g, cond=p["cond"])) == 0.0
    # an error shared by all anchors of a joint: the joint term adds the same squared error again
    off = torch.zeros_like(p["x"])
    off[..., 0] = 0.2
    per = d.loss(X0Oracle(p["x"] + off), p["x"], g, cond=p["cond"], weights=p["weights"], reduce=False)
    torch.testing.assert_close(per, torch.full((3,), 0.04 / 4 + 0.04 / 3), rtol=1e-5, atol=1e-7)
    with pytest.raises(GshoiError, match="cond"):
        d.loss(X0Oracle(p["x"]), p["x"], g)


def test_conditional_training_learns_the_corruption_and_stops_early(tmp_path):
    train, val = _pairs(64, 3), _pairs(16, 4)
    cfg = TrainConfig(steps=4000, batch=16, lr=3e-3, warmup=10, val_every=50, val_windows=16, ckpt_every=4000,
                      log_every=50, threads=1, ema_decay=0.9, val_timesteps=3, val_t0=200, val_steps=2,
                      patience=3)  # fmt: skip
    s = train_diffusion(train, val, cfg, tmp_path / "c", model_cfg=ModelConfig(**TINY, conditional=True),
                        repr_config={"name": "test", "config": {"scale": 0.05}}, progress=False)  # fmt: skip
    best = s["best"]
    # the input's decoded-joint error is that of the shift; the network removes most of it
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
