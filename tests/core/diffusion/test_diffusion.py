"""Diffusion schedule, samplers, network, training, checkpoints and the train CLI."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from gshoi.diffusion import (
    DenoiserNet,
    GaussianDiffusion,
    ModelConfig,
    TrainConfig,
    load_checkpoint,
    save_checkpoint,
    train_diffusion,
)
from gshoi.diffusion.checkpoint import load_train_state
from gshoi.diffusion.train import lr_at, param_hash
from gshoi.errors import FileFormatError, GshoiError, MissingFileError, ShapeError

TINY = dict(frames=4, joints=21, anchors=3, channels=4, width=32, layers=1, heads=2, ff=64, anchor_width=16)


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _alphabar_numpy(T=1000, b0=1e-4, b1=0.02):
    betas = b0 + (b1 - b0) * np.arange(T) / (T - 1)
    out, acc = [], 1.0
    for b in betas:
        acc *= 1.0 - b
        out.append(acc)
    return np.array(out)


class Oracle:
    """Returns the exact noise of a known x0 at step t (ᾱ from an independent numpy product)."""

    def __init__(self, x0: torch.Tensor):
        self.x0 = x0
        self.ab = torch.tensor(_alphabar_numpy(), dtype=torch.float64)

    def __call__(self, x, t):
        a = self.ab[t].to(x).reshape(-1, *([1] * (x.dim() - 1)))
        return (x - a.sqrt() * self.x0) / (1 - a).sqrt()


def _random_head(model: DenoiserNet, seed: int = 0) -> DenoiserNet:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        w = model.head_out[1].weight
        w.copy_(torch.randn(w.shape, generator=g) * 0.1)
    return model


# --- schedule ---------------------------------------------------------------------------
def test_alphas_cumprod_matches_direct_product():
    d = GaussianDiffusion()
    np.testing.assert_allclose(d.alphas_cumprod.numpy(), _alphabar_numpy(), rtol=1e-12)
    assert d.betas[0].item() == pytest.approx(1e-4) and d.betas[-1].item() == pytest.approx(0.02)
    assert d.posterior_variance[0].item() == 0.0


def test_q_sample_marginal_mean_and_std():
    d = GaussianDiffusion()
    g = torch.Generator().manual_seed(0)
    n = 40000
    ab = _alphabar_numpy()
    for t in (0, 100, 500, 999):
        x0 = torch.full((n, 2), 1.5)
        x0[:, 1] = -0.7
        xt = d.q_sample(x0, torch.full((n,), t), torch.randn(n, 2, generator=g))
        sd = math.sqrt(1 - ab[t])
        mean = xt.mean(0).numpy()
        np.testing.assert_allclose(mean, np.sqrt(ab[t]) * np.array([1.5, -0.7]), atol=5 * sd / math.sqrt(n))
        np.testing.assert_allclose(xt.std(0).numpy(), [sd, sd], rtol=0.03)


@pytest.mark.parametrize("t0", [0, 37, 200, 999])
@pytest.mark.parametrize("steps,eta", [(1, 0.0), (7, 0.0), (10, 1.0), (2000, 0.0)])
def test_ddim_with_oracle_recovers_x0(t0, steps, eta):
    g = torch.Generator().manual_seed(1)
    x0 = torch.randn(3, 5, generator=g, dtype=torch.float64)
    d = GaussianDiffusion()
    x_t = d.q_sample(x0, t0, torch.randn(3, 5, generator=g, dtype=torch.float64))
    out = d.sample_ddim(Oracle(x0), x_t, t0, steps, generator=g, eta=eta)
    torch.testing.assert_close(out, x0, atol=1e-9, rtol=1e-9)


def test_ddpm_with_oracle_recovers_x0():
    g = torch.Generator().manual_seed(2)
    x0 = torch.randn(4, 6, generator=g, dtype=torch.float64)
    d = GaussianDiffusion()
    x_t = d.q_sample(x0, 150, torch.randn_like(x0))
    out = d.sample_ddpm(Oracle(x0), x_t, 150, generator=g)
    torch.testing.assert_close(out, x0, atol=1e-9, rtol=1e-9)


def test_ddim_timesteps_strided_and_bounded():
    d = GaussianDiffusion()
    assert d.ddim_timesteps(200, 5) == [200, 150, 100, 50, 0]
    assert d.ddim_timesteps(3, 50) == [3, 2, 1, 0]
    assert d.ddim_timesteps(9, 1) == [9]


@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
def test_denoise_with_oracle_and_seeds(sampler):
    g = torch.Generator().manual_seed(3)
    x0 = torch.randn(2, 4, 21, 3, 4, generator=g, dtype=torch.float64)
    d = GaussianDiffusion()
    # the oracle knows the clean x0; whatever noisy input, the chain must end on x0
    oracle = Oracle(x0.repeat(3, 1, 1, 1, 1))
    noisy = x0 + 0.1 * torch.randn(x0.shape, generator=g, dtype=torch.float64)
    out = d.denoise(oracle, noisy, t0=60, sampler=sampler, steps=6, seeds=3, generator=g)
    torch.testing.assert_close(out, x0, atol=1e-8, rtol=1e-8)


def test_denoise_seeded_and_single_window():
    torch.manual_seed(0)
    model = _random_head(DenoiserNet(ModelConfig(**TINY)))
    d = GaussianDiffusion()
    x = torch.randn(2, 4, 21, 3, 4)
    a = d.denoise(model, x, t0=50, steps=4, seeds=2, generator=torch.Generator().manual_seed(7))
    b = d.denoise(model, x, t0=50, steps=4, seeds=2, generator=torch.Generator().manual_seed(7))
    c = d.denoise(model, x, t0=50, steps=4, seeds=2, generator=torch.Generator().manual_seed(8))
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert (a - c).abs().max() > 1e-4
    one = d.denoise(model, x[0], t0=50, steps=4, generator=torch.Generator().manual_seed(7))
    assert one.shape == x[0].shape
    with pytest.raises(GshoiError, match="sampler"):
        d.denoise(model, x, sampler="euler")
    with pytest.raises(GshoiError, match="t0"):
        d.denoise(model, x, t0=1000)
    with pytest.raises(ShapeError):
        d.denoise(model, x[0, 0])
    with pytest.raises(GshoiError, match="NaN"):
        d.denoise(model, x * float("nan"))


# --- network ----------------------------------------------------------------------------
def test_model_shape_and_anchor_permutation_equivariance():
    torch.manual_seed(0)
    model = _random_head(DenoiserNet(ModelConfig(**{**TINY, "anchors": 6}))).eval()
    g = torch.Generator().manual_seed(4)
    x = torch.randn(2, 4, 21, 6, 4, generator=g)
    t = torch.tensor([5, 700])
    with torch.no_grad():
        eps = model(x, t)
        perm = torch.randperm(6, generator=g)
        eps_p = model(x[:, :, :, perm], t)
        other = model(x[:, :, :, :4], t)  # any anchor count works
    assert eps.shape == x.shape and other.shape == (2, 4, 21, 4, 4)
    assert eps.abs().max() > 1e-3  # not trivially zero
    torch.testing.assert_close(eps_p, eps[:, :, :, perm], atol=1e-5, rtol=1e-5)
    # and it is not invariant per anchor: different anchors get different outputs
    assert (eps[:, :, :, 0] - eps[:, :, :, 1]).abs().max() > 1e-4
    with pytest.raises(ShapeError):
        model(x[..., :3], t)
    with pytest.raises(ShapeError):
        model(x, t[:1])


def test_model_config_roundtrip_and_validation():
    cfg = ModelConfig(**TINY)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(FileFormatError, match="unknown"):
        ModelConfig.from_dict({**cfg.to_dict(), "depth": 3})
    with pytest.raises(ValueError, match="divisible"):
        ModelConfig(width=30, heads=4)


def test_lr_schedule():
    cfg = TrainConfig(steps=100, warmup=10, lr=1.0, min_lr_ratio=0.1)
    assert lr_at(0, cfg) == pytest.approx(0.1)
    assert lr_at(9, cfg) == pytest.approx(1.0)
    assert lr_at(99, cfg) == pytest.approx(0.1, abs=1e-3)
    assert lr_at(55, cfg) == pytest.approx(0.55, abs=0.01)
    c2 = TrainConfig(steps=100, warmup=10, lr=1.0, schedule="constant")
    assert lr_at(80, c2) == 1.0


# --- training ---------------------------------------------------------------------------
def _data(n: int, seed: int = 0, frames: int = 4) -> torch.Tensor:
    """Smooth structured windows: a few random trajectories, not white noise."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(n, 1, 21, 3, 4, generator=g)
    drift = 0.3 * torch.randn(n, 1, 21, 3, 4, generator=g)
    f = torch.linspace(0, 1, frames).reshape(1, frames, 1, 1, 1)
    return 2.0 + 3.0 * (base + f * drift)


def test_tiny_model_overfits_tiny_dataset(tmp_path):
    x = _data(4)
    cfg = TrainConfig(
        steps=300,
        batch=16,
        lr=3e-3,
        warmup=10,
        val_every=300,
        val_windows=4,
        ckpt_every=300,
        log_every=25,
        threads=1,
        ema_decay=0.9,
        val_timesteps=6,
    )
    s0 = train_diffusion(
        x,
        x,
        TrainConfig(**{**cfg.__dict__, "steps": 1, "val_every": 1}),
        tmp_path / "a",
        model_cfg=ModelConfig(**TINY),
        repr_config={"name": "test"},
        progress=False,
    )
    s = train_diffusion(
        x, x, cfg, tmp_path / "b", model_cfg=ModelConfig(**TINY), repr_config={"name": "test"}, progress=False
    )
    assert s["steps_run"] == 300 and s["step"] == 300
    assert s["val_loss"] < 0.5 * s0["val_loss"], (s0["val_loss"], s["val_loss"])
    assert s["final_loss"] < 0.5 * s["first_loss"]
    logs = [json.loads(line) for line in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert any("val_loss" in r for r in logs) and any("loss" in r for r in logs)
    # the model learned the data's scale: normalisation stats are stored with the weights
    model, cfg_json = load_checkpoint(tmp_path / "b")
    assert cfg_json["versions"]["torch"] == torch.__version__  # what trained it, with the checkpoint
    torch.testing.assert_close(model.x_mean, x.reshape(-1, 4).mean(0), atol=1e-4, rtol=1e-4)
    assert cfg_json["representation"] == {"name": "test"} and cfg_json["step"] == 300
    assert cfg_json["diffusion"]["T"] == 1000 and cfg_json["train"]["steps"] == 300
    assert cfg_json["wall_time_s"] > 0 and "command" in cfg_json


def test_resume_continues_and_matches_uninterrupted(tmp_path):
    x, v = _data(6, 1), _data(3, 2)
    common = dict(
        batch=4,
        lr=1e-3,
        warmup=3,
        schedule="constant",
        val_every=4,
        val_windows=3,
        ckpt_every=3,
        log_every=2,
        val_timesteps=3,
    )
    kw = dict(model_cfg=ModelConfig(**TINY), repr_config={"name": "test"}, progress=False)
    full = train_diffusion(x, v, TrainConfig(steps=8, **common), tmp_path / "full", **kw)
    part = train_diffusion(x, v, TrainConfig(steps=5, **common), tmp_path / "part", **kw)
    assert part["step"] == 5
    resumed = train_diffusion(x, v, TrainConfig(steps=8, **common), tmp_path / "part", **kw)
    assert resumed["start_step"] == 5 and resumed["steps_run"] == 3 and resumed["step"] == 8
    assert resumed["param_hash"] == full["param_hash"]
    assert json.loads((tmp_path / "part" / "config.json").read_text())["step"] == 8
    again = train_diffusion(x, v, TrainConfig(steps=8, **common), tmp_path / "part", **kw)
    assert again["steps_run"] == 0
    with pytest.raises(GshoiError, match="different network"):
        train_diffusion(
            x,
            v,
            TrainConfig(steps=9, **common),
            tmp_path / "part",
            **{**kw, "model_cfg": ModelConfig(**{**TINY, "width": 64})},
        )
    fresh = train_diffusion(x, v, TrainConfig(steps=2, **common), tmp_path / "part", resume=False, **kw)
    assert fresh["start_step"] == 0


def test_train_rejects_bad_data(tmp_path):
    kw = dict(model_cfg=ModelConfig(**TINY), repr_config={}, progress=False)
    with pytest.raises(ShapeError):
        train_diffusion(torch.zeros(3, 4, 21, 3, 5), None, TrainConfig(steps=1), tmp_path, **kw)
    bad = _data(3)
    bad[0, 0, 0, 0, 0] = float("nan")
    with pytest.raises(GshoiError, match="NaN"):
        train_diffusion(bad, None, TrainConfig(steps=1), tmp_path, **kw)


# --- checkpoints ------------------------------------------------------------------------
def test_checkpoint_roundtrip_identical_outputs(tmp_path):
    torch.manual_seed(0)
    cfg = ModelConfig(**TINY)
    model, ema = _random_head(DenoiserNet(cfg), 1), _random_head(DenoiserNet(cfg), 2)
    model.set_normalization(torch.tensor([1.0, 2, 3, 4]), torch.tensor([0.5, 1, 2, 3]))
    ema.set_normalization(torch.tensor([1.0, 2, 3, 4]), torch.tensor([0.5, 1, 2, 3]))
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x = torch.randn(2, 4, 21, 3, 4)
    t = torch.tensor([3, 400])
    GaussianDiffusion().loss(model, x).backward()
    opt.step()
    save_checkpoint(tmp_path, model, ema=ema, optimizer=opt, config={"model": cfg.to_dict()}, step=7)
    loaded, conf = load_checkpoint(tmp_path)
    assert conf["step"] == 7 and not loaded.training
    with torch.no_grad():
        torch.testing.assert_close(loaded(x, t), ema.eval()(x, t), rtol=0, atol=0)
        assert not torch.equal(loaded(x, t), model.eval()(x, t))
    m2, e2 = DenoiserNet(cfg), DenoiserNet(cfg)
    o2 = torch.optim.AdamW(m2.parameters(), lr=1e-3)
    st = load_train_state(tmp_path, m2, ema=e2, optimizer=o2)
    assert st["step"] == 7 and param_hash(m2) == param_hash(model) and param_hash(e2) == param_hash(ema)
    for p_old, p_new in zip(model.parameters(), m2.parameters(), strict=True):
        s_old, s_new = opt.state[p_old], o2.state[p_new]
        torch.testing.assert_close(s_old["exp_avg_sq"], s_new["exp_avg_sq"], rtol=0, atol=0)
        assert float(s_old["step"]) == float(s_new["step"])


def test_load_errors_are_clear(tmp_path):
    with pytest.raises(MissingFileError, match="does not exist"):
        load_checkpoint(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingFileError, match=r"config\.json"):
        load_checkpoint(tmp_path / "empty")
    cfg = ModelConfig(**TINY)
    d = tmp_path / "ck"
    save_checkpoint(d, DenoiserNet(cfg), config={"model": cfg.to_dict()}, step=1)
    good = (d / "config.json").read_text()
    (d / "config.json").write_text(good[:-5])
    with pytest.raises(FileFormatError, match="not valid JSON"):
        load_checkpoint(d)
    js = json.loads(good)
    js["model"]["width"] = 64
    (d / "config.json").write_text(json.dumps(js))
    with pytest.raises(FileFormatError, match="shape"):
        load_checkpoint(d)
    (d / "config.json").write_text(good)
    (d / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(FileFormatError, match="safetensors"):
        load_checkpoint(d)
    (d / "model.safetensors").unlink()
    with pytest.raises(MissingFileError, match=r"model\.safetensors"):
        load_checkpoint(d)
    with pytest.raises(MissingFileError, match=r"state\.json"):
        load_train_state(d, DenoiserNet(cfg))


# --- CLI --------------------------------------------------------------------------------
def _parser():
    from gshoi.cli.train import register

    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="command", required=True))
    return p


TINY_ARGS = ["--width", "32", "--layers", "1", "--heads", "2", "--ff", "64", "--anchor-width", "16"]
PRIOR = ["--noise", "none"]  # the unconditional prior on clean windows (pairs: test_conditional.py)


def test_cli_train_from_cache_files(tmp_path):
    save_file({"x": _data(5)}, str(tmp_path / "train.safetensors"))
    save_file({"x": _data(2, 3)}, str(tmp_path / "val.safetensors"))
    args = _parser().parse_args(
        [
            "train",
            "--train-cache",
            str(tmp_path / "train.safetensors"),
            "--val-cache",
            str(tmp_path / "val.safetensors"),
            "--out",
            str(tmp_path / "ck"),
            "--steps",
            "4",
            "--batch",
            "4",
            "--val-every",
            "2",
            "--ckpt-every",
            "2",
            "--no-progress",
            "--repr",
            "anchor",
            "--summary-json",
            str(tmp_path / "s{rank}.json"),
            *TINY_ARGS,
            *PRIOR,
        ]
    )
    assert args.func(args) == 0
    _, cfg = load_checkpoint(tmp_path / "ck")
    assert cfg["step"] == 4 and cfg["representation"]["name"] == "anchor" and cfg["model"]["anchors"] == 3
    assert json.loads((tmp_path / "s0.json").read_text())["step"] == 4
    bad = _parser().parse_args(["train", "--out", str(tmp_path / "x")])
    with pytest.raises(GshoiError, match="--data"):
        bad.func(bad)
    missing = _parser().parse_args(
        ["train", "--train-cache", str(tmp_path / "no.safetensors"), "--out", "x", *PRIOR]
    )
    with pytest.raises(MissingFileError):
        missing.func(missing)
    clean = _parser().parse_args(["train", "--train-cache", str(tmp_path / "no.safetensors"), "--out", "x"])
    with pytest.raises(GshoiError, match="--noise none"):  # clean windows cannot train the conditional net
        clean.func(clean)


def test_cli_train_builds_caches_with_representation(tmp_path, monkeypatch):
    calls = []

    class FakeRepr:
        name = "j2gs"

        @property
        def config(self):
            return {"n_anchors": 3}

    def build_cache(data_dir, split, rep, **kw):
        calls.append((str(data_dir), split, rep.name, kw["window"]))
        return {"x": _data(4 if split == "train" else 2, seed=len(calls))}

    from gshoi.reprs import cache, registry

    monkeypatch.setattr(registry, "get_representation", lambda name, **cfg: FakeRepr())
    monkeypatch.setattr(cache, "build_cache", build_cache)

    from gshoi.data import dataset

    class FakeDS:
        def sequences(self, split=None):
            return ["s1"]

    monkeypatch.setattr(dataset.Dataset, "open", classmethod(lambda cls, root: FakeDS()))
    args = _parser().parse_args(
        [
            "train",
            "--data",
            str(tmp_path / "ds"),
            "--out",
            str(tmp_path / "ck"),
            "--steps",
            "2",
            "--batch",
            "2",
            "--window",
            "4",
            "--no-progress",
            *TINY_ARGS,
            *PRIOR,
        ]
    )
    assert args.func(args) == 0
    assert [c[1] for c in calls] == ["train", "val"] and calls[0][3] == 4
    _, cfg = load_checkpoint(tmp_path / "ck")
    assert cfg["representation"]["name"] == "j2gs" and cfg["representation"]["config"] == {"n_anchors": 3}
    assert cfg["data"] == {"train_windows": 4, "val_windows": 2}
