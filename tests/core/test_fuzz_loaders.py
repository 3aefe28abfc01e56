"""Every core loader under mutated and generated inputs: valid finite data or a GshoiError that names
the file (and the field), never another exception, a hang, a RuntimeWarning or an allocation out of
proportion to the file (gshoi.testing.fuzz). A seeded subset; `python bench/reliability.py` runs
≥ 1,000 inputs per loader. ``GSHOI_FUZZ_N`` sets the inputs per loader here."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from synthetic_mano import make_model, mirror_model

from gshoi.errors import FileFormatError
from gshoi.testing import fuzz
from gshoi.testing import fuzz_targets as T

N = fuzz.environ_int("GSHOI_FUZZ_N", 60)


def _mano_hand(tmp_path_factory):
    from gshoi.hand.mano import ManoHand

    path = tmp_path_factory.mktemp("mano") / "MANO_RIGHT.pkl"
    path.write_bytes(pickle.dumps(make_model(seed=3), protocol=2))
    return ManoHand(path)


TARGETS = {
    "ply": lambda f: T.ply_target(),
    "pose_track": lambda f: T.pose_track_target(),
    "recording": lambda f: T.recording_target(),
    "dataset": lambda f: T.dataset_target(),
    "dataset_preset": lambda f: T.preset_target(),
    "checkpoint": lambda f: T.checkpoint_target(shipped=False),
    "mano_model": lambda f: T.mano_target([make_model(seed=1), mirror_model(make_model(seed=2))]),
    "mano_sequence": lambda f: T.mano_sequence_target(_mano_hand(f)),
}


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_loader_survives_mutated_inputs(name, tmp_path_factory):
    n = max(10, N // 2) if name in ("checkpoint", "mano_model") else N  # the slow loaders
    stats = fuzz.run_target(TARGETS[name](tmp_path_factory), n, seed=0)
    assert stats["inputs"] == n and stats["failures"] == 0, fuzz.summarize(stats)
    assert stats["refused"] > 0 and stats["ok"] > 0  # the mutations reach both outcomes


def _target(load, tmp_path):
    good = tmp_path / "good.npz"
    np.savez(good, x=np.ones(3, np.float32))
    return fuzz.Target("planted", load, fuzz.file_seeds([good]), None)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the planted overflow
def test_the_runner_flags_what_a_loader_must_never_do(tmp_path):
    def raw_error(path):
        raise TypeError("unsupported operand")

    def bad_advice(path):
        raise FileFormatError(f"{path}: object arrays; if you trust the file use allow_pickle=True")

    def nameless(path):
        raise FileFormatError("bad input")

    def overflow(path):
        return float(np.exp(np.float32(1e4)))  # RuntimeWarning: overflow

    for load in (raw_error, bad_advice, nameless, overflow):
        stats = fuzz.run_target(_target(load, tmp_path), 5, seed=0)
        assert stats["failures"] == 5, (load.__name__, stats)
    ok = fuzz.run_target(_target(lambda p: dict(np.load(p)), tmp_path), 1, seed=0)
    assert ok["failures"] == 0 and ok["ok"] == 1
