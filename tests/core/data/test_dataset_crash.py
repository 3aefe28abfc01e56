"""`gshoi dataset make` survives crashes: a build interrupted at any file write, stopped at
--max-seconds or by SIGTERM, or SIGKILLed at random moments (subprocesses) resumes to a dataset
that equals an uninterrupted build file for file (timings aside). The full 20-run version is
bench/reliability_crash.py; the grasps here come from the seeded stand-in helpers.fake_grasps."""

from __future__ import annotations

import json

import pytest
import yaml
from helpers import fake_grasps, load_bench

from gshoi import io as gio
from gshoi.data import build

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

FAMILIES = ["box", "can"]  # can is held out in the built-in presets: a train and a test object


@pytest.fixture
def fake(monkeypatch):
    monkeypatch.setattr(build, "GRASP_FN", fake_grasps)


def _argv(out, preset, *extra):
    return ["dataset", "make", "--out", str(out), "--preset", str(preset), "--families", *FAMILIES,
            "--sequences-per-object", "2", "--no-sim-filter", "--quiet", *extra]  # fmt: skip


@pytest.fixture(scope="module")
def preset(tmp_path_factory):
    path = tmp_path_factory.mktemp("preset") / "tiny.yaml"
    path.write_text(yaml.safe_dump(load_bench("reliability_crash").TINY_PRESET))
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory, preset):
    """An uninterrupted build, and how many files it wrote (atomic replaces)."""
    from gshoi.cli.main import main

    out = tmp_path_factory.mktemp("ref") / "ds"
    count = {"n": 0}
    real = gio.os.replace

    def counting(a, b):
        count["n"] += 1
        return real(a, b)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(build, "GRASP_FN", fake_grasps)
        mp.setattr(gio.os, "replace", counting)
        assert main(_argv(out, preset)) == 0
    return out, count["n"]


def _state(out):
    return load_bench("reliability_crash").dataset_state(out)


class _Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs (not even ``except Exception``)."""


@pytest.mark.parametrize("at", [0.3, 0.95])  # in phase 1 (objects), in phase 2 (noise)
def test_interrupted_at_a_file_write_resumes_identically(tmp_path, fake, monkeypatch, preset, reference, at):
    from gshoi.cli.main import main

    ref, writes = reference
    n = max(1, round(at * writes))
    real, count = gio.os.replace, {"n": 0}

    def dying(a, b):
        count["n"] += 1
        if count["n"] == n:
            raise _Killed
        return real(a, b)

    monkeypatch.setattr(gio.os, "replace", dying)
    with pytest.raises(_Killed):
        main(_argv(tmp_path / "ds", preset))
    monkeypatch.setattr(gio.os, "replace", real)
    assert main(_argv(tmp_path / "ds", preset)) == 0
    got, temps = _state(tmp_path / "ds")
    want, _ = _state(ref)
    assert temps == [] and load_bench("reliability_crash").differences(got, want) == []


def test_max_seconds_stops_cleanly_and_resumes(tmp_path, fake, capsys, preset, reference):
    from gshoi.cli.main import main

    out = tmp_path / "ds"
    assert main(_argv(out, preset, "--max-seconds", "0")) == 3  # ≥ 1 object per run, then the stop
    err = capsys.readouterr().err
    assert "gshoi: stopped:" in err and "1 of 2 objects are built" in err and "rerun the same command" in err
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "stopped" and list(m["objects"]) == ["box-0000"]
    assert main(_argv(out, preset)) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "complete" and m["timings"]["objects_skipped"] == 1
    assert load_bench("reliability_crash").differences(_state(out)[0], _state(reference[0])[0]) == []


def test_sigkill_at_random_moments_subprocess(tmp_path):
    """CI subset of bench/reliability_crash.py: one run of `gshoi dataset make` stopped by SIGTERM
    (exit 3), then SIGKILLed twice at seeded random moments, then resumed to the reference."""
    bench = load_bench("reliability_crash")
    setup = bench.DatasetSetup(fake=True, families=FAMILIES, sequences=2)
    rep = bench.crash_dataset(tmp_path, setup, runs=1, kills=(2, 2), seed=0, clean_stops=(), sigterm_first=1)
    assert rep["failures"] == [] and rep["resumed_ok"] == rep["identical"] == rep["runs"] == 1, rep
    assert rep["kills"] >= 1 and rep["frames_or_steps_lost"] == 0 and rep["leftover_temp_files"] == 0, rep
    assert rep["sigterm_stops"] == rep["sigterm_exit3"] == 1, rep


@pytest.mark.slow
def test_deadline_with_worker_processes(tmp_path, monkeypatch, preset, reference):
    """With --workers 2 a passed deadline lets one object start, then stops; the rerun (again with
    workers) completes the reference dataset."""
    from gshoi.data.build import build_dataset
    from gshoi.errors import Stopped

    monkeypatch.setattr(build, "GRASP_FN", "helpers:fake_grasps")  # imported by name in the workers
    kw = {"families": FAMILIES, "sequences_per_object": 2, "progress": False, "workers": 2,
          "command": json.loads((reference[0] / "manifest.json").read_text())["command"]}  # fmt: skip
    with pytest.raises(Stopped, match="1 of 2 objects") as exc:
        build_dataset(tmp_path / "ds", str(preset), deadline=0.0, **kw)
    assert exc.value.result["status"] == "stopped" and len(exc.value.result["objects"]) == 1
    build_dataset(tmp_path / "ds", str(preset), **kw)
    bench = load_bench("reliability_crash")
    assert bench.differences(_state(tmp_path / "ds")[0], _state(reference[0])[0]) == []
