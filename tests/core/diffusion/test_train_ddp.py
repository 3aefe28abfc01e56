"""`gshoi train` under torchrun with two CPU ranks (DDP, gloo backend)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch
from helpers import REPO_ROOT
from safetensors.torch import save_file

from gshoi.diffusion import load_checkpoint


def test_ddp_two_ranks_gloo(tmp_path: Path):
    g = torch.Generator().manual_seed(0)
    base = torch.randn(6, 1, 21, 3, 4, generator=g)
    x = 1.0 + 2.0 * base.expand(6, 4, 21, 3, 4).contiguous()
    save_file({"x": x}, str(tmp_path / "train.safetensors"))
    save_file({"x": x[:2].clone()}, str(tmp_path / "val.safetensors"))
    out = tmp_path / "ck"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
        "-m",
        "gshoi.cli",
        "train",
        "--noise",
        "none",
        "--train-cache",
        str(tmp_path / "train.safetensors"),
        "--val-cache",
        str(tmp_path / "val.safetensors"),
        "--out",
        str(out),
        "--steps",
        "30",
        "--batch",
        "8",
        "--lr",
        "3e-3",
        "--warmup",
        "2",
        "--val-every",
        "30",
        "--val-windows",
        "2",
        "--ckpt-every",
        "15",
        "--log-every",
        "5",
        "--no-progress",
        "--summary-json",
        str(tmp_path / "s{rank}.json"),
        "--width",
        "32",
        "--layers",
        "1",
        "--heads",
        "2",
        "--ff",
        "64",
        "--anchor-width",
        "16",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO_ROOT)}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    s0 = json.loads((tmp_path / "s0.json").read_text())
    s1 = json.loads((tmp_path / "s1.json").read_text())
    assert s0["world_size"] == 2 and s1["rank"] == 1 and s0["step"] == s1["step"] == 30
    # DDP keeps the replicas in lockstep although each rank drew its own batches
    assert s0["param_hash"] == s1["param_hash"]
    assert s0["final_loss"] < s0["first_loss"]
    model, cfg = load_checkpoint(out)
    assert cfg["step"] == 30 and cfg["world_size"] == 2 and cfg["train"]["batch"] == 8
    with torch.no_grad():
        eps = model(x[:2], torch.tensor([10, 500]))
    assert eps.shape == x[:2].shape and torch.isfinite(eps).all()
    logs = (out / "log.jsonl").read_text().splitlines()
    steps = [json.loads(r)["step"] for r in logs if "loss" in json.loads(r)]
    assert steps == sorted(set(steps)) == [5, 10, 15, 20, 25, 30]  # one writer: rank 0
