"""The one atomic writer (gshoi.io.atomic_path / atomic_write) and the writers built on it: a writer
killed or failing mid-write leaves the old file (or none), never a partial one, and its temporary
file is removed, or ignored by readers and cleaned up by the next run."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from helpers import REPO_ROOT

from gshoi import io as gio
from gshoi.io import TEMP_TAG, atomic_path, atomic_write, is_temp, remove_stale_temps


class DiskFull(OSError):
    pass


def _half_then_fail(data: bytes, fh) -> None:
    fh.write(data[: len(data) // 2])
    fh.flush()
    raise DiskFull("simulated: no space left on device")


def _only_file(d):
    return sorted(p.name for p in d.iterdir())


def test_atomic_write_replaces_whole_file(tmp_path):
    p = tmp_path / "sub" / "report.json"
    assert atomic_write(p, '{"a": 1}') == p  # creates the directory
    atomic_write(p, b'{"a": 2}')
    assert json.loads(p.read_text()) == {"a": 2}
    assert _only_file(p.parent) == ["report.json"]


def test_temp_name_keeps_suffix_and_is_hidden(tmp_path):
    with atomic_path(tmp_path / "gt.npz") as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".npz" and tmp.name.startswith(".")
        assert TEMP_TAG in tmp.name and str(os.getpid()) in tmp.name and is_temp(tmp)
        tmp.write_bytes(b"x")
    assert not is_temp(tmp_path / "gt.npz")


def test_failing_writer_keeps_old_file_and_removes_temp(tmp_path, monkeypatch):
    p = tmp_path / "manifest.json"
    atomic_write(p, "old")
    real_open = open

    class HalfFile:
        def __init__(self, *a, **k):
            self.fh = real_open(*a, **k)

        def write(self, data):
            _half_then_fail(data, self.fh)

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    monkeypatch.setattr(gio, "open", HalfFile, raising=False)
    with pytest.raises(DiskFull):
        atomic_write(p, "new content " * 1000)
    assert p.read_text() == "old" and _only_file(tmp_path) == ["manifest.json"]
    with pytest.raises(FileNotFoundError, match="wrote nothing"):  # a writer that wrote nothing
        with atomic_path(tmp_path / "empty.bin"):
            pass
    assert not (tmp_path / "empty.bin").exists()


def test_pose_track_save_failing_midway_keeps_old(tmp_path, monkeypatch, hand):
    from gshoi.data.track import PoseTrack

    pose = torch.zeros(3, 16, 3)
    a = PoseTrack.from_pose(hand, pose, torch.zeros(3, 3), object_id="a")
    p = a.save(tmp_path / "gt.npz")
    real = np.savez

    def half_savez(fh, **arrays):
        buf = io.BytesIO()
        real(buf, **arrays)
        _half_then_fail(buf.getvalue(), fh)

    monkeypatch.setattr(np, "savez", half_savez)
    b = PoseTrack.from_pose(hand, pose + 0.1, torch.ones(3, 3), object_id="b")
    with pytest.raises(DiskFull):
        b.save(p)
    assert PoseTrack.load(p).object_id == "a" and _only_file(tmp_path) == ["gt.npz"]
    monkeypatch.undo()
    assert b.save(tmp_path / "noext") == tmp_path / "noext.npz"  # as np.savez named it before


def test_write_ply_failing_midway_keeps_old(tmp_path, monkeypatch):
    from pathlib import Path

    from gshoi.gaussians import Gaussians
    from gshoi.gaussians.ply import read_ply, write_ply

    def sphere_gaussians(n, seed):
        g = torch.Generator().manual_seed(seed)
        q = torch.randn(n, 4, generator=g)
        scales, opacity = (
            torch.rand(n, 2, generator=g) * 0.05 + 1e-5,
            torch.rand(n, generator=g).clamp(0.01, 0.99),
        )
        means, sh = torch.randn(n, 3, generator=g), torch.randn(n, 1, 3, generator=g)
        return Gaussians(means, q / q.norm(dim=-1, keepdim=True), scales, opacity, sh)

    g = sphere_gaussians(64, seed=0)
    p = write_ply(g, tmp_path / "gaussians.ply")
    before = p.read_bytes()
    real_open = Path.open

    def half_open(self, mode="r", *a, **k):
        fh = real_open(self, mode, *a, **k)
        if "w" in mode:
            real_write = fh.write
            written = []

            def write(data):
                written.append(len(data))
                if len(written) == 2:  # the header went through, half the table does
                    real_write(data[: len(data) // 2])
                    raise DiskFull("simulated")
                return real_write(data)

            fh.write = write
        return fh

    monkeypatch.setattr(Path, "open", half_open)
    with pytest.raises(DiskFull):
        write_ply(sphere_gaussians(128, seed=1), p)
    monkeypatch.undo()
    assert p.read_bytes() == before and read_ply(p).num == 64
    assert _only_file(tmp_path) == ["gaussians.ply"]


def test_checkpoint_save_failing_midway_keeps_previous(tmp_path, monkeypatch):
    from gshoi.diffusion import checkpoint as ck
    from gshoi.diffusion.model import DenoiserNet, ModelConfig

    cfg = ModelConfig(frames=4, anchors=3, width=32, layers=1, heads=2, ff=64, anchor_width=16)
    torch.manual_seed(0)
    m = DenoiserNet(cfg)
    opt = torch.optim.AdamW(m.parameters())
    ck.save_checkpoint(tmp_path, m, ema=m, optimizer=opt, config={"model": cfg.to_dict()}, step=1)
    old = {n: (tmp_path / n).read_bytes() for n in _only_file(tmp_path)}
    real = ck.save_file

    def half_save_file(tensors, path, metadata=None):
        buf = tmp_path.parent / "whole.safetensors"
        real(tensors, str(buf), metadata=metadata)
        with open(path, "wb") as fh:
            _half_then_fail(buf.read_bytes(), fh)

    monkeypatch.setattr(ck, "save_file", half_save_file)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(1.0)
    with pytest.raises(DiskFull):
        ck.save_checkpoint(tmp_path, m, ema=m, optimizer=opt, config={"model": cfg.to_dict()}, step=2)
    assert {n: (tmp_path / n).read_bytes() for n in _only_file(tmp_path)} == old
    assert ck.read_train_state(tmp_path)["step"] == 1


def test_manifest_and_reports_are_atomic(tmp_path, monkeypatch):
    """DatasetWriter.write_manifest fails midway: the previous manifest stays readable."""
    from gshoi.data.dataset import Dataset, DatasetWriter

    w = DatasetWriter(tmp_path, preset="t")
    w.write_manifest()
    before = (tmp_path / "manifest.json").read_text()
    monkeypatch.setattr(gio.os, "replace", lambda *a: (_ for _ in ()).throw(DiskFull("simulated")))
    w.info["preset"] = "changed"
    with pytest.raises(DiskFull):
        w.write_manifest()
    assert (tmp_path / "manifest.json").read_text() == before
    assert Dataset.open(tmp_path).manifest["preset"] == "t" and _only_file(tmp_path) == ["manifest.json"]


_WRITER = """
import sys
from gshoi.io import atomic_write
path, n = sys.argv[1], int(sys.argv[2])
i = 0
while True:
    atomic_write(path, bytes([i % 251]) * n)
    i += 1
    print(i, flush=True)
"""


def test_sigkill_during_large_writes_never_leaves_partial_file(tmp_path):
    """A process rewriting an 8 MB file in a loop is SIGKILLed at random moments: the file is
    always absent or one whole version; the dead writer's temporary file is cleaned up."""
    n = 8 << 20
    target = tmp_path / "big.bin"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    rng = np.random.default_rng(0)
    removed = tries = 0
    while tries < 4 or (removed == 0 and tries < 16):  # a loaded machine may need more tries
        tries += 1
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(target), str(n)], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)  # fmt: skip
        assert p.stdout.readline()  # at least one version written
        time.sleep(float(rng.uniform(0.0, 0.3)))
        p.send_signal(signal.SIGKILL)
        p.wait()
        data = target.read_bytes()
        assert len(data) == n and data == data[:1] * n  # whole, one version
        removed += remove_stale_temps(tmp_path)
        assert _only_file(tmp_path) == ["big.bin"]
    assert removed >= 1  # some kill did land mid-write (the loop is nearly all writing)


def test_remove_stale_temps_spares_live_writers(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "a").mkdir()
    stale = tmp_path / "a" / f".gt{TEMP_TAG}{dead.pid}-0000.npz"
    live = tmp_path / f".manifest{TEMP_TAG}{os.getpid()}-0000.json"
    odd = tmp_path / f".x{TEMP_TAG}notapid.json"
    keep = tmp_path / "gt.npz"
    for f in (stale, live, odd, keep):
        f.write_bytes(b"x")
    assert remove_stale_temps(tmp_path) == 2
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == sorted([live.name, keep.name])
    assert remove_stale_temps(tmp_path / "missing") == 0


def test_build_resumes_a_directory_holding_only_a_dead_temp(tmp_path):
    """A build killed during its first manifest write left only a temporary file: not 'foreign'."""
    from gshoi.data.build import _check_out
    from gshoi.errors import GshoiError

    out = tmp_path / "ds"
    out.mkdir()
    (out / f".manifest{TEMP_TAG}999999-abcd.json").write_text('{"form')
    _check_out(out)  # no error
    (out / "notes.txt").write_text("mine")
    with pytest.raises(GshoiError, match="not a gshoi dataset"):
        _check_out(out)
