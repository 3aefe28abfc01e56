"""Denoiser checkpoints from elsewhere (config.json + model.safetensors, as `gshoi denoise
--checkpoint DIR` loads them): fuzzed directories load or are refused naming the file and field;
the header is compared with the network before any weight is read."""

from __future__ import annotations

import json
import struct
import tracemalloc
from pathlib import Path

import pytest
import torch

from gshoi.denoiser import Denoiser
from gshoi.errors import FileFormatError
from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import checkpoint_samples, checkpoint_target

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def tiny() -> dict[str, bytes]:
    return checkpoint_samples(shipped=False)[0].files  # j2gs, a small network


def _dir(tmp_path: Path, files: dict[str, bytes], **edits) -> Path:
    d = tmp_path / "ckpt"
    d.mkdir(exist_ok=True)
    for name, data in {**files, **edits}.items():
        (d / name).write_bytes(data)
    return d


def _config(files, edit) -> bytes:
    cfg = json.loads(files["config.json"])
    edit(cfg)
    return json.dumps(cfg).encode()


def _header(files) -> tuple[dict, bytes]:
    b = files["model.safetensors"]
    (n,) = struct.unpack("<Q", b[:8])
    return json.loads(b[8 : 8 + n]), b[8 + n :]


def _st(header: dict, data: bytes) -> bytes:
    text = json.dumps(header).encode()
    return struct.pack("<Q", len(text)) + text + data


def test_fuzzed_checkpoints_load_or_are_refused_by_name():
    fuzz.assert_clean(checkpoint_target(shipped=False), 100, seed=0)


def test_a_valid_tiny_checkpoint_loads(tmp_path, tiny):
    den = Denoiser(_dir(tmp_path, tiny))
    assert den.model.cfg.width == 16 and den.repr.name == "j2gs" and den.diffusion.T == 1000


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda c: c["model"].update(ff=2**31), r"'model' section: .*ModelConfig\.ff must be an integer in"),
        (lambda c: c["model"].update(width="wide"), r"ModelConfig\.width must be an integer"),
        (lambda c: c["model"].update(joints=[0] * 5000), r"ModelConfig\.joints must be an integer"),
        (lambda c: c["diffusion"].update(T=10**9), r"diffusion\.T = 1000000000 must be an integer in"),
        (lambda c: c["diffusion"].update(T=[1, 2]), r"diffusion\.T = \[1, 2\] must be"),
        (lambda c: c["diffusion"].update(beta_start=0.5), r"diffusion: .*beta_start"),
        (
            lambda c: c["representation"]["config"].update(far="x"),
            r"representation\.config: .*far = 'x' must be",
        ),
        (
            lambda c: c["representation"]["config"].update(size={}),
            r"representation\.config\.size = \{\} must be",
        ),
        (
            lambda c: c["representation"]["config"].update(n_anchors=0),
            r"representation\.config: .*n_anchors=0",
        ),
        (lambda c: c.update(version="1"), r"'version' must be an integer"),
        (lambda c: c.update(inference=[1]), r"'inference' must be an object"),
        (lambda c: c["inference"].update(t0=5000), r"inference\.t0 = 5000 must be an integer"),
        (lambda c: c["inference"].update(fit={"trans": -1}), r"inference\.fit\.trans = -1"),
        (lambda c: c["inference"].update(gain="0.7"), r"inference\.gain = '0\.7' must be a number"),
        (lambda c: c["inference"].update(online_gain=9.0), r"inference\.online_gain = 9\.0 must be"),
        (lambda c: c["representation"].update(pairs=[]), r"representation\.pairs must be an object"),
    ],
)
def test_bad_configs_are_refused_naming_the_field(tmp_path, tiny, edit, match):
    d = _dir(tmp_path, tiny, **{"config.json": _config(tiny, edit)})
    tracemalloc.start()
    try:
        with pytest.raises(FileFormatError, match=rf"config\.json: .*{match}|config\.json: {match}"):
            Denoiser(d)
        assert tracemalloc.get_traced_memory()[1] < 64 << 20
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda h: h["frame_emb"].update(shape=[10**12]), r"tensor 'frame_emb' has shape \[1000000000000\]"),
        (lambda h: h["frame_emb"].update(dtype="I8"), r"tensor 'frame_emb': entry .* needs a float dtype"),
        (
            lambda h: h["anchor_mlp.2.bias"].update(data_offsets=[0, 32]),
            r"tensor '.*' ?'?s? ?data_offsets overlap",
        ),
        (lambda h: h.pop("anchor_mlp.0.bias"), r"missing \['anchor_mlp\.0\.bias'\]"),
        (lambda h: h["frame_emb"].update(data_offsets=[0, 10**12]), r"tensor 'frame_emb': data_offsets"),
    ],
)
def test_bad_safetensors_headers_are_refused_naming_the_tensor(tmp_path, tiny, edit, match):
    header, data = _header(tiny)
    edit(header)
    d = _dir(tmp_path, tiny, **{"model.safetensors": _st(header, data)})
    with pytest.raises(FileFormatError, match=rf"model\.safetensors: .*{match}"):
        Denoiser(d)


def test_non_finite_weights_and_a_zero_data_scale_are_refused(tmp_path, tiny):
    from safetensors.torch import load_file, save_file

    d = _dir(tmp_path, tiny)
    sd = load_file(d / "model.safetensors")
    sd["joint_emb"][3, 2] = float("nan")
    save_file(sd, d / "model.safetensors")
    with pytest.raises(FileFormatError, match=r"model\.safetensors: tensor 'joint_emb' holds NaN or Inf"):
        Denoiser(d)
    sd["joint_emb"][3, 2] = 0.0
    sd["x_std"] = torch.zeros_like(sd["x_std"])
    save_file(sd, d / "model.safetensors")
    with pytest.raises(FileFormatError, match=r"model\.safetensors: tensor 'x_std' .* must be positive"):
        Denoiser(d)


def test_a_config_that_disagrees_with_the_weights_names_both(tmp_path, tiny):
    d = _dir(tmp_path, tiny, **{"config.json": _config(tiny, lambda c: c["model"].update(joints=1))})
    with pytest.raises(FileFormatError, match=r"tensor 'joint_emb' has shape \[21, 16\] .*joints=1"):
        Denoiser(d)
