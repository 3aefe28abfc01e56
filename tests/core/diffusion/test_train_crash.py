"""Training survives crashes: a save interrupted between its files, dropout, a clean stop at
--max-seconds / SIGTERM and SIGKILLs at random moments (subprocesses) all resume to weights that
equal an uninterrupted run's bit for bit. The full 20-run version is bench/reliability_crash.py."""

from __future__ import annotations

import json

import pytest
import torch
from helpers import load_bench

from gshoi.diffusion import checkpoint as ck
from gshoi.diffusion.model import ModelConfig
from gshoi.diffusion.train import TrainConfig, train_diffusion
from gshoi.errors import Stopped

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

TINY = dict(frames=4, joints=21, anchors=3, channels=4, width=32, layers=1, heads=2, ff=64, anchor_width=16)
COMMON = dict(
    batch=4, lr=1e-3, warmup=3, val_every=4, val_windows=3, ckpt_every=3, log_every=2, val_timesteps=3
)


def _data(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    base, drift = torch.randn(n, 1, 21, 3, 4, generator=g), torch.randn(n, 1, 21, 3, 4, generator=g)
    return 2.0 + 3.0 * (base + 0.3 * torch.linspace(0, 1, 4).reshape(1, 4, 1, 1, 1) * drift)


X, V = _data(6, 1), _data(3, 2)


def _train(out, steps=9, dropout=0.1, schedule="cosine", **kw):
    cfg, net = (
        TrainConfig(steps=steps, schedule=schedule, **COMMON),
        ModelConfig(**{**TINY, "dropout": dropout}),
    )
    return train_diffusion(X, V, cfg, out, model_cfg=net, repr_config={"name": "test"}, progress=False, **kw)


def _same_checkpoint(a, b, only_tensors: bool = False) -> None:
    bench = load_bench("reliability_crash")
    sa, sb = bench.checkpoint_state(a)[0], bench.checkpoint_state(b)[0]
    if only_tensors:
        sa, sb = ({k: v for k, v in x.items() if k.endswith(".safetensors")} for x in (sa, sb))
    assert bench.differences(sa, sb) == []


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ck"
    return out, _train(out)


class _Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs (not even ``except Exception``)."""


@pytest.mark.parametrize("files_written", [0, 1, 2, 3])
def test_save_interrupted_between_files_resumes_identically(tmp_path, monkeypatch, reference, files_written):
    """The save at step 6 is cut after ``files_written`` of its four files (train_state, state.json,
    model.safetensors, config.json). Before the fix, model.safetensors (the EMA) was written first
    and read back as the EMA on resume, so a kill after it paired step 6's EMA with step 3's
    weights and the resumed run diverged."""
    count = {"n": 0, "armed": False}
    real_t, real_j = ck._write_tensors, ck._write_json

    def gate(real):
        def write(path, *a):
            if count["armed"]:
                if count["n"] == files_written:
                    raise _Killed
                count["n"] += 1
            return real(path, *a)

        return write

    real_save = ck.save_checkpoint

    def save(directory, *a, step, **k):
        count["armed"] = step == 6
        return real_save(directory, *a, step=step, **k)

    monkeypatch.setattr(ck, "_write_tensors", gate(real_t))
    monkeypatch.setattr(ck, "_write_json", gate(real_j))
    monkeypatch.setattr("gshoi.diffusion.train.save_checkpoint", save)
    out = tmp_path / "ck"
    with pytest.raises(_Killed):
        _train(out)
    monkeypatch.undo()
    assert ck.read_train_state(out)["step"] == (6 if files_written >= 1 else 3)
    resumed = _train(out)
    assert resumed["param_hash"] == reference[1]["param_hash"]
    _same_checkpoint(out, reference[0])


def test_dropout_resume_is_bit_identical(tmp_path):
    """With dropout, torch's global RNG is part of the state: it is reseeded per step (before, a
    resumed run drew other dropout masks than an uninterrupted one)."""
    full = _train(tmp_path / "full", schedule="constant")
    part = _train(tmp_path / "ck", steps=5, schedule="constant")
    assert part["step"] == 5
    state = torch.random.get_rng_state()
    torch.rand(1000)  # whatever the caller's global RNG holds does not matter
    resumed = _train(tmp_path / "ck", schedule="constant")
    torch.random.set_rng_state(state)
    assert resumed["start_step"] == 5 and resumed["param_hash"] == full["param_hash"]
    _same_checkpoint(tmp_path / "ck", tmp_path / "full", only_tensors=True)  # (the logs differ: --steps 5)


def test_deadline_stops_after_a_step_and_resumes(tmp_path, reference):
    """Stopped at step 1 (not a checkpoint step, mid log window): the stop saves step 1; the log
    and the weights of the resumed run equal the uninterrupted run's."""
    with pytest.raises(Stopped, match="step 1 of 9") as exc:
        _train(tmp_path / "ck", deadline=0.0)
    assert exc.value.result["stopped"] and exc.value.result["step"] == 1
    assert ck.read_train_state(tmp_path / "ck")["step"] == 1
    assert _train(tmp_path / "ck")["param_hash"] == reference[1]["param_hash"]
    _same_checkpoint(tmp_path / "ck", reference[0])


def test_cli_max_seconds_exit_code_and_summary(tmp_path, capsys):
    from safetensors.torch import save_file

    from gshoi.cli.main import main

    save_file({"x": X.contiguous()}, str(tmp_path / "train.safetensors"))
    net = ["--width", "32", "--layers", "1", "--heads", "2", "--ff", "64", "--anchor-width", "16"]
    args = ["train", "--noise", "none", "--train-cache", str(tmp_path / "train.safetensors"),
            "--out", str(tmp_path / "ck"),
            "--steps", "6", "--batch", "4", "--ckpt-every", "3", "--no-progress", *net,
            "--summary-json", str(tmp_path / "s.json")]  # fmt: skip
    assert main([*args, "--max-seconds", "0"]) == 3
    err = capsys.readouterr().err
    assert "gshoi: stopped:" in err and "--max-seconds 0 reached" in err and "rerun the same command" in err
    assert json.loads((tmp_path / "s.json").read_text())["stopped"] is True
    assert main(args) == 0
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["stopped"] is False and s["start_step"] == 1 and s["step"] == 6


def test_log_is_trimmed_on_resume(tmp_path):
    """Records after the checkpoint a run resumes from (and a torn last line) are dropped."""
    out = tmp_path / "ck"
    _train(out, steps=6)
    log = out / "log.jsonl"
    lines = log.read_text().splitlines()
    log.write_text(
        "\n".join(lines) + '\n{"step": 7, "loss": 1.0}\n{"step": 8, "lo'
    )  # later records, a torn one
    assert ck.read_train_state(out)["step"] == 6
    _train(out, steps=6)  # resumes at step 6 (nothing left to do): the log keeps what step 6 had
    assert log.read_text().splitlines() == lines


def test_sigkill_at_random_moments_subprocess(tmp_path):
    """CI subset of bench/reliability_crash.py: one run of `gshoi train` stopped by SIGTERM (exit 3),
    then SIGKILLed twice at seeded random moments, then resumed to the uninterrupted result."""
    bench = load_bench("reliability_crash")
    rep = bench.crash_train(
        tmp_path, bench.TrainSetup(steps=100), runs=1, kills=(2, 2), seed=0, clean_stops=(), sigterm_first=1
    )
    assert rep["failures"] == [] and rep["resumed_ok"] == rep["identical"] == rep["runs"] == 1, rep
    assert rep["kills"] >= 1 and rep["frames_or_steps_lost"] == 0 and rep["leftover_temp_files"] == 0, rep
    assert rep["sigterm_stops"] == rep["sigterm_exit3"] == 1, rep


@pytest.mark.slow
def test_ddp_ranks_stop_together_and_resume(tmp_path):
    """Under torchrun (two gloo ranks) --max-seconds 0 stops both ranks after the same step (each
    exits 3; torchrun itself reports a failed worker), and the rerun ends as an uninterrupted run."""
    import os
    import subprocess
    import sys

    from helpers import REPO_ROOT
    from safetensors.torch import save_file

    save_file({"x": X.contiguous()}, str(tmp_path / "train.safetensors"))
    net = ["--width", "32", "--layers", "1", "--heads", "2", "--ff", "64", "--anchor-width", "16"]

    def run(out, *extra):
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m",
               "gshoi.cli", "train", "--noise", "none", "--train-cache", str(tmp_path / "train.safetensors"),
               "--out", str(out),
               "--steps", "12", "--batch", "4", "--ckpt-every", "6", "--log-every", "3", "--no-progress",
               "--dropout", "0.1", "--summary-json", str(out) + "-s{rank}.json", *net, *extra]  # fmt: skip
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO_ROOT)}
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path)

    ref = run(tmp_path / "ref")
    assert ref.returncode == 0, ref.stderr[-3000:]
    stop = run(tmp_path / "ck", "--max-seconds", "0")
    assert stop.returncode != 0 and stop.stderr.count("gshoi: stopped:") == 2, stop.stderr[-3000:]
    s0, s1 = (json.loads((tmp_path / f"ck-s{r}.json").read_text()) for r in (0, 1))
    assert s0["stopped"] and s1["stopped"] and s0["step"] == s1["step"] == 1
    again = run(tmp_path / "ck")
    assert again.returncode == 0, again.stderr[-3000:]
    assert (
        json.loads((tmp_path / "ck-s0.json").read_text())["param_hash"]
        == json.loads((tmp_path / "ref-s0.json").read_text())["param_hash"]
    )
    _same_checkpoint(tmp_path / "ck", tmp_path / "ref")
