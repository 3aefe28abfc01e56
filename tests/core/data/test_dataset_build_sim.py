"""The builder's grasp synthesiser choice (preset ``synth: sim | v1``, ``gshoi dataset make --synth``):
the kind schedule, the injection, the CLI wiring, and one real ``synth: sim`` build."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
import yaml

from gshoi.data import build
from gshoi.data.build import PRESETS, SIM_GRASP_KINDS, build_dataset, load_preset, object_kinds
from gshoi.errors import GshoiError

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py

FIT = {"num_gaussians": 200, "iters": 5, "image_size": 32, "views": 8}


def test_sim_kinds_mirror_the_synthesiser():
    from sim.synth.templates import GRASP_KINDS

    assert SIM_GRASP_KINDS == GRASP_KINDS


def test_kind_schedule_rotates_per_object():
    sim = {"synth": "sim", "grasp_kinds": None}
    assert object_kinds(sim, 0) == list(SIM_GRASP_KINDS)
    assert object_kinds(sim, 7) == ["pinch", "lateral", "hook", "power", "precision"]  # 7 mod 5 = 2
    assert object_kinds({"synth": "sim", "grasp_kinds": ["hook", "pinch"]}, 3) == ["pinch", "hook"]
    assert object_kinds({"synth": "v1", "grasp_kinds": None}, 5) is None  # v1's own default schedule
    assert object_kinds({"synth": "v1", "grasp_kinds": ["power", "pinch"]}, 1) == ["power", "pinch"]
    with pytest.raises(GshoiError, match="empty list"):
        object_kinds({"synth": "sim", "grasp_kinds": []}, 0)
    # the small preset's 16 objects start every kind's schedule at least 3 times
    from gshoi.data.families import FAMILIES

    n = len(FAMILIES) * PRESETS["small"]["instances_per_family"]
    firsts = [object_kinds(PRESETS["small"], i)[0] for i in range(n)]
    want = {k: 3 + (i == 0) for i, k in enumerate(SIM_GRASP_KINDS)}  # 16 = 4 + 3 + 3 + 3 + 3
    assert {k: firsts.count(k) for k in SIM_GRASP_KINDS} == want


def test_preset_synth_field_is_checked():
    assert load_preset({"base": "small", "synth": "v1"})["synth"] == "v1"
    with pytest.raises(GshoiError, match=r"preset field 'synth' = 'v3' must be one of sim, v1"):
        load_preset({"base": "small", "synth": "v3"})
    with pytest.raises(GshoiError, match=r"'max_attempts' = 0 must be null or an integer ≥ 1"):
        load_preset({"base": "small", "max_attempts": 0})


def test_sim_without_an_injected_synthesiser_is_refused(tmp_path):
    with pytest.raises(GshoiError, match="synth: sim needs the MuJoCo grasp synthesiser injected"):
        build_dataset(tmp_path / "ds", {"base": "small", "fit": FIT}, families=["box"], progress=False)
    with pytest.raises(GshoiError, match=r"unknown kind\(s\) \['hook'\] for synth v1"):
        build_dataset(tmp_path / "ds", {"base": "small", "grasp_kinds": ["power", "hook"]}, synth="v1")
    with pytest.raises(GshoiError, match=r"unknown kind\(s\) \['grip'\] for synth sim"):
        build_dataset(tmp_path / "ds", {"base": "small", "grasp_kinds": ["grip"]}, synthesizer=len)
    with pytest.raises(GshoiError, match="--synth must be one of"):
        build_dataset(tmp_path / "ds", "small", families=["box"], synth="v2", progress=False)
    assert not (tmp_path / "ds").exists()


# -- the CLI ------------------------------------------------------------------------------------------
def _run(argv):
    from gshoi.cli.dataset import register

    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(argv)
    return args.func(args)


@pytest.fixture
def captured(monkeypatch):
    """Replaces build_dataset with a recorder of its keyword arguments (the CLI imports it lazily)."""
    seen: dict = {}

    def fake(out, preset, **kw):
        seen.update(kw, out=out, preset=preset)
        return {"objects": {}, "sequences": {}, "splits": {}}

    monkeypatch.setattr(build, "build_dataset", fake)
    monkeypatch.setattr("gshoi.data.dataset.manifest_summary", lambda m: {})
    return seen


def test_cli_synth_flag_reaches_the_builder(tmp_path, captured, monkeypatch):
    from gshoi.cli.dataset import SIM_SYNTHESIZER

    base = ["dataset", "make", "--out", str(tmp_path / "ds"), "--quiet"]
    _run(base)  # the small preset's own synth: sim
    assert captured["synth"] == "sim" and captured["synthesizer"] == SIM_SYNTHESIZER
    assert captured["accept_factory"] is None
    _run([*base, "--synth", "v1", "--no-sim-filter"])
    assert captured["synth"] == "v1" and captured["synthesizer"] is None
    assert captured["accept_factory"] is None
    _run([*base, "--synth", "v1"])  # v1 with its six-direction filter, as before
    assert captured["accept_factory"].__name__ == "six_direction_filter"
    v1 = tmp_path / "v1.yaml"
    v1.write_text(yaml.safe_dump({"base": "small", "synth": "v1"}))
    _run([*base, "--preset", str(v1), "--synth", "sim"])  # the flag overrides the preset file
    assert captured["synth"] == "sim" and captured["synthesizer"] == SIM_SYNTHESIZER
    with pytest.raises(GshoiError, match="--no-sim-filter applies to --synth v1 only"):
        _run([*base, "--no-sim-filter"])
    monkeypatch.setitem(__import__("sys").modules, "mujoco", None)  # import mujoco → ImportError
    extra = r"mujoco is not installed: pip install 'gshoi\[sim\]' \(the sim extra\)"
    with pytest.raises(GshoiError, match=extra):
        _run(base)
    _run([*base, "--synth", "v1", "--no-sim-filter"])  # v1 without a filter needs no mujoco
    assert captured["synth"] == "v1"


# -- one real synth: sim build --------------------------------------------------------------------------
@pytest.mark.slow  # 3-10 s on the shared 2-core box
def test_sim_build_writes_moving_format2_tracks(tmp_path):
    """sphere (1 object, 1 power grasp) with the real MuJoCo synthesiser through the CLI: a format-2
    gt.npz with the synthesiser's phases and a lifted object; the manifest records kind and synth."""
    from gshoi.cli.main import main
    from gshoi.data.dataset import Dataset
    from gshoi.data.track import PHASES
    from sim.synth.synthesize import PHASE_FRAMES, synthesize_sim_grasps

    preset = tmp_path / "p.yaml"
    doc = {"base": "small", "fit": FIT, "grasp_kinds": ["power"], "max_attempts": 24,
           "noise": {"calibration_frames": 100, "tracker": False}}  # fmt: skip
    preset.write_text(yaml.safe_dump(doc))
    out = tmp_path / "ds"
    rc = main(["dataset", "make", "--out", str(out), "--preset", str(preset), "--families", "sphere",
               "--sequences-per-object", "1", "--quiet"])  # fmt: skip
    assert rc == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["synth"]["name"] == "sim" and m["synth"]["function"].endswith(":synthesize_sim_grasps")
    assert m["sim_filter"] is None and m["versions"]["builder"] == str(build.BUILDER_VERSION)
    (sid, entry), = m["sequences"].items()  # fmt: skip
    assert entry["synth"] == "sim" and entry["kind"] == "power"
    with np.load(out / "sequences" / sid / "gt.npz") as z:
        assert int(z["format_version"]) == 2 and {"object_rot", "object_trans", "phase"} <= set(z.files)
    gt = Dataset.open(out).load_track(sid)
    # frames and phases are the synthesiser's (the preset's frames: 40 is not used)
    assert len(gt) == entry["frames"] == sum(PHASE_FRAMES.values()) != PRESETS["small"]["frames"]
    counts = {PHASES[i]: int((gt.phase == i).sum()) for i in range(len(PHASES)) if (gt.phase == i).any()}
    assert entry["phases"] == counts == PHASE_FRAMES
    assert not gt.static and entry["object_moved_mm"] == pytest.approx(
        1e3 * np.linalg.norm(gt.object_trans - gt.object_trans[0], axis=1).max(), rel=1e-5
    )
    assert entry["object_moved_mm"] >= 50.0  # the lift-and-move carries it ≥ 5 cm
    for key in ("drift_mm", "outcomes", "attempts"):
        assert key in entry["stats"], key
    meta = json.loads((out / "objects" / entry["object"] / "meta.json").read_text())
    assert meta["synth"] == "sim" and meta["grasp_outcomes"] == entry["stats"]["outcomes"]
    assert sum(meta["grasp_outcomes"].values()) == entry["stats"]["attempts"]  # stopped at the first accept
    # the same call of the synthesiser, outside the builder, gives the same track (seeded by the oid)
    from gshoi.data.families import make_object
    from gshoi.hand import OpenHand

    again = synthesize_sim_grasps(OpenHand(side="right"), make_object("sphere", 0), 1,
                                  seed=build.derive_seed(0, entry["object"], "grasps"), kinds=["power"],
                                  max_attempts=24)  # fmt: skip
    np.testing.assert_allclose(again[0].track.keypoints, gt.keypoints, atol=1e-6)
