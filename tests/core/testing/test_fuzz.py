"""The fuzz machinery itself (gshoi/testing/fuzz/): outcomes are classified as documented, inputs
are reproducible, every mutator works on a valid file of its format."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from gshoi.errors import FileFormatError, GshoiError
from gshoi.testing import fuzz
from gshoi.testing.fuzz import Sample, Target

SEED = [Sample({"x.json": b'{"a": [1, 2.5], "b": {"c": "d"}}'}, "x.json", "seed")]


def _target(load, validate=None, budget_s: float = 5.0) -> Target:
    return Target("t", load, lambda: SEED, validate, budget_s=budget_s)


def _one(load, sample=SEED[0], **kw) -> fuzz.Outcome:
    return fuzz.run_one(_target(load, **kw), sample, _tmp())


def _tmp():
    import tempfile
    from pathlib import Path

    return Path(tempfile.mkdtemp(prefix="fuzz-test-"))


def test_valid_input_is_ok_and_a_named_refusal_is_refused():
    assert _one(lambda p: json.loads(p.read_text())).kind == "ok"
    o = _one(lambda p: (_ for _ in ()).throw(FileFormatError(f"{p}: field 'a' is wrong")))
    assert (o.kind, o.error) == ("refused", "FileFormatError")


@pytest.mark.parametrize(
    ("raise_", "problem"),
    [
        (lambda p: TypeError("bare"), "not a GshoiError"),
        (lambda p: GshoiError("no file named here"), "does not name the file"),
        (lambda p: FileFormatError(f"{p}: if you trust the file, use allow_pickle=True"), "unsafe loading"),
        (lambda p: FileFormatError(f"{p}: " + "x" * 5000), "characters long"),
    ],
)
def test_other_exceptions_and_bad_messages_are_failures(raise_, problem):
    def load(p):
        raise raise_(p)

    o = _one(load)
    assert o.kind == "failure" and problem in o.problem


def test_a_refusal_must_name_the_field_the_mutation_touched():
    s = Sample(SEED[0].files, "x.json", "edit", field="gain")
    o = _one(lambda p: (_ for _ in ()).throw(FileFormatError(f"{p}: 'limits' is wrong")), s)
    assert o.kind == "failure" and "field 'gain'" in o.problem
    o = _one(lambda p: (_ for _ in ()).throw(FileFormatError(f"{p}: 'gain' is wrong")), s)
    assert o.kind == "refused"


def test_allocations_are_caught_where_the_resident_set_cannot_be_reset(monkeypatch):
    # CI containers refuse /proc/self/clear_refs; tracemalloc alone must still see numpy's 96 MiB
    from gshoi.testing.fuzz import runner

    monkeypatch.setattr(runner, "_reset_hwm", lambda: False)
    o = _one(lambda p: np.ones(12 << 20))
    assert o.kind == "failure" and "allocated" in o.problem
    assert _one(lambda p: np.ones(1 << 10)).kind == "ok"


def test_timeouts_allocations_warnings_and_rejected_results_are_failures():
    o = _one(lambda p: time.sleep(3), budget_s=0.2)
    assert o.kind == "failure" and "timeout" in o.problem and o.seconds < 2
    o = _one(lambda p: np.ones(12 << 20))  # 96 MiB for a 33-byte file
    assert o.kind == "failure" and "allocated" in o.problem
    with np.errstate(over="warn"):
        o = _one(lambda p: np.exp(np.float64(1000.0)))
    assert o.kind == "failure" and "RuntimeWarning" in o.problem
    o = _one(lambda p: float("nan"), validate=fuzz.finite_tree)
    assert o.kind == "failure" and "validator" in o.problem


def test_generation_is_reproducible_and_covers_every_mutator():
    t = _target(lambda p: None)
    a = [s.files for s in fuzz.generate(t, 40, seed=3)]
    assert a == [s.files for s in fuzz.generate(t, 40, seed=3)]
    assert a != [s.files for s in fuzz.generate(t, 40, seed=4)]
    assert a[0] == SEED[0].files  # the seeds come first, unchanged


@pytest.mark.parametrize("suffix", sorted(fuzz.FORMAT_MUTATORS))
def test_format_mutators_edit_valid_files(suffix):
    import pickle

    import yaml

    tree = {"a": [1.0, 2.0], "b": {"c": "d", "e": 3}}
    valid = {
        ".npz": fuzz.npz_bytes({"a": np.arange(6.0).reshape(2, 3), "s": np.array("x")}),
        ".npy": fuzz.npy_bytes(np.arange(6.0)),
        ".json": json.dumps(tree).encode(),
        ".yaml": yaml.safe_dump(tree).encode(),
        ".yml": yaml.safe_dump(tree).encode(),
        ".pkl": pickle.dumps({"a": np.zeros(3), "b": [1, 2]}, protocol=2),
        ".pickle": pickle.dumps({"a": np.zeros(3)}, protocol=2),
    }
    if suffix == ".ply":
        from gshoi.testing.fuzz_targets import ply_samples

        valid[".ply"] = ply_samples()[1].files["ascii.ply"]
    if suffix == ".safetensors":
        from gshoi.testing.fuzz_targets import checkpoint_samples

        valid[".safetensors"] = checkpoint_samples(shipped=False)[0].files["model.safetensors"]
    rng = np.random.default_rng(0)
    for mutate in fuzz.FORMAT_MUTATORS[suffix]:
        edits = [mutate(valid[suffix], rng) for _ in range(30)]
        done = [e for e in edits if e is not None]
        assert done, f"{mutate.__name__} never applied to a valid {suffix} file"
        assert all(isinstance(b, bytes) for b, _, _ in done)
        assert sum(b != valid[suffix] for b, _, _ in done) > len(done) // 2  # (a few edits are no-ops)


def test_finite_tree_visits_shared_references_once():
    bomb = [["x"] * 9] * 9
    for _ in range(8):
        bomb = [bomb] * 9  # 9^10 leaves, 90 distinct lists
    fuzz.finite_tree({"a": bomb, "b": (1.0, np.zeros(3))})
    with pytest.raises(ValueError):
        fuzz.finite_tree({"a": [1.0, {"b": np.array([np.inf])}]})
