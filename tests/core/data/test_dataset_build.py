"""Benchmark dataset builder, its CLI and the contact sheet (tiny settings, stand-in grasps)."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from helpers import REPO_ROOT

from gshoi.data import build
from gshoi.data.build import PRESETS, assign_splits, build_dataset, derive_seed, load_preset
from gshoi.data.dataset import Dataset
from gshoi.data.noise import PosePCA, apply_noise, noise_from_dict
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError

#: The builder's machinery with the fast stand-in grasps: synth v1 (the stand-ins replace GRASP_FN).
TINY = {"base": "small", "synth": "v1", "frames": 40, "grasp_kinds": ["power"],
        "fit": {"num_gaussians": 200, "iters": 5, "image_size": 32, "views": 8},
        "splits": {"held_out_families": ["bottle", "torus"]},
        "noise": {"calibration_frames": 300}}  # fmt: skip
FAMILIES = ["box", "torus"]  # torus is held out in TINY


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


@dataclass
class _Grasp:
    track: PoseTrack
    kind: str
    stats: dict = field(default_factory=dict)


_SIDE_GRASPS: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}


def standin_grasps(hand, mesh, n, *, seed, kinds=None, frames=40, fps=30.0, object_id="", accept=None, **_):
    """A stand-in for gshoi.data.grasps.synthesize_grasps: side grasps from ±x/±y, held with
    small seeded finger motion (so the pose PCA has variance), filtered by ``accept``."""
    from sim.constructed_grasp import side_grasp

    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        approach = ("+x", "-y", "-x", "+y")[k % 4]
        key = (object_id, approach)
        if key not in _SIDE_GRASPS:
            _SIDE_GRASPS[key] = side_grasp(hand, mesh, approach=approach, rounds=3)
        pose, trans = _SIDE_GRASPS[key]
        t = np.linspace(0.0, 1.0, frames)[:, None, None]
        wiggle = (
            0.05 * np.sin(2 * np.pi * (t + rng.uniform(0, 1, (1, 15, 3)))) * rng.uniform(0.5, 1, (1, 15, 3))
        )
        P = pose[None].repeat(frames, 1, 1).clone()
        P[:, 1:] += torch.as_tensor(wiggle, dtype=torch.float32)
        track = PoseTrack.from_pose(hand, P, trans[None].repeat(frames, 1), object_id=object_id, fps=fps)
        result = accept(track) if accept is not None else {"success": True}
        if result["success"]:
            out.append(_Grasp(track, ("power", "precision")[k % 2], {"approach": approach, "filter": result}))
    return out


@pytest.fixture
def calls(monkeypatch):
    """Counts fits and grasp calls per object; installs the stand-in synthesiser."""
    from gshoi.gaussians.object_fit import fit_object_gaussians

    seen = {"fit": [], "grasps": [], "fail": set()}

    def fit(mesh, **kw):
        seen["fit"].append(mesh.metadata.get("id"))
        return fit_object_gaussians(mesh, **kw)

    def grasps(hand, mesh, n, **kw):
        seen["grasps"].append(kw["object_id"])
        if kw["object_id"] in seen["fail"]:
            raise RuntimeError("simulated crash")
        return standin_grasps(hand, mesh, n, **kw)

    monkeypatch.setattr(build, "FIT_FN", fit)
    monkeypatch.setattr(build, "GRASP_FN", grasps)
    return seen


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny built dataset (box in train, torus held out), shared by the read-only tests."""
    from gshoi.gaussians.object_fit import fit_object_gaussians

    out = tmp_path_factory.mktemp("tiny") / "ds"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(build, "FIT_FN", fit_object_gaussians)
        mp.setattr(build, "GRASP_FN", standin_grasps)
        manifest = build_dataset(out, TINY, families=FAMILIES, sequences_per_object=2, progress=False)
    return out, manifest


# -- presets and splits -----------------------------------------------------------------------------
def test_yaml_presets_match_embedded():
    with open(REPO_ROOT / "configs" / "benchmark.yaml") as f:
        cfg = yaml.safe_load(f)
    assert cfg["presets"] == PRESETS


def test_presets_hold_out_two_families_and_sizes():
    from gshoi.data.families import FAMILIES

    for name, p in PRESETS.items():
        assert len(p["splits"]["held_out_families"]) >= 2, name
        assert p["synth"] == "sim" and p["families"] == "all", name
    small, full = PRESETS["small"], PRESETS["full"]
    # small: every family, and enough objects that the kind rotation starts every kind somewhere
    n_small = len(FAMILIES) * small["instances_per_family"]
    assert n_small * small["sequences_per_object"] * 0.5 >= 24 and n_small >= len(build.SIM_GRASP_KINDS)
    # full: the requested sequences per split (assign_splits on the real plan) leave room for the
    # objects that yield fewer than requested: ≥ 700 / 100 / 150 at 70 % of the request
    n = full["instances_per_family"]
    objs = [(f"{f}-{i:04d}", f) for f in FAMILIES for i in range(n)]
    sp = full["splits"]
    split = assign_splits(objs, held_out_families=sp["held_out_families"],
                          test_instances_per_family=sp["test_instances_per_family"],
                          val_instances_per_family=sp["val_instances_per_family"])  # fmt: skip
    per = {s: list(split.values()).count(s) * full["sequences_per_object"] for s in ("train", "val", "test")}
    assert per["train"] * 0.7 >= 700 and per["val"] * 0.7 >= 100 and per["test"] * 0.7 >= 150, per
    assert per == {"train": 1008, "val": 168, "test": 360}  # docs/dataset.md's presets table
    assert sum(s == "test" for o, s in split.items() if o.split("-")[0] not in sp["held_out_families"]) > 0
    custom = load_preset({"base": "full", "fit": {"iters": 7}})
    assert custom["fit"] == {**PRESETS["full"]["fit"], "iters": 7}
    with pytest.raises(GshoiError, match="unknown preset field"):
        load_preset({"base": "small", "fitt": {}})
    with pytest.raises(GshoiError, match="unknown preset"):
        load_preset("medium")


def test_assign_splits_rule():
    objs = [(f"{f}-{i:04d}", f) for f in ("box", "mug", "cone") for i in range(3)] + [("can-0000", "can")]
    objs += [(f"user-{c}", "user") for c in "abcd"]
    s = assign_splits(
        objs, held_out_families=["cone"], test_instances_per_family=1, val_instances_per_family=1
    )
    assert [s[f"cone-{i:04d}"] for i in range(3)] == ["test"] * 3
    assert [s[f"box-{i:04d}"] for i in range(3)] == ["train", "val", "test"]
    assert s["can-0000"] == "train"  # fewer than 3 instances: nothing held out
    assert [s[f"user-{c}"] for c in "abcd"] == ["train", "train", "train", "test"]  # round(4 * 0.25) = 1
    s2 = assign_splits(objs, held_out_families=[], test_instances_per_family=2, val_instances_per_family=2)
    assert [s2[f"mug-{i:04d}"] for i in range(3)] == ["train", "test", "test"]  # one stays in train


def test_derive_seed_stable_and_distinct():
    a = derive_seed(0, "box-0000_g00", "paper")
    assert a == derive_seed(0, "box-0000_g00", "paper") and 0 <= a < 2**63
    assert len({a, derive_seed(1, "box-0000_g00", "paper"), derive_seed(0, "box-0000_g01", "paper"),
                derive_seed(0, "box-0000_g00", "tracker")}) == 4  # fmt: skip


# -- the build --------------------------------------------------------------------------------------
def test_manifest_keys_and_object_splits(tiny):
    out, m = tiny
    for key in ("format", "version", "seed", "seeds", "noise", "hand_model", "splits", "objects",
                "sequences", "preset", "command", "timings", "versions", "held_out_families"):  # fmt: skip
        assert key in m, key
    assert m["status"] == "complete" and m["held_out_families"] == ["torus"]
    assert {"gshoi", "manifold3d", "mujoco", "builder"} <= set(m["versions"])
    ds = Dataset.open(out)
    assert ds.objects("train") == ["box-0000"] and ds.objects("test") == ["torus-0000"]
    for split in ("train", "test"):
        assert len(ds.sequences(split)) == 2
        assert {ds.object_of(s) for s in ds.sequences(split)} == set(ds.objects(split))
    assert ds.object_meta("torus-0000")["family"] == "torus"
    assert ds.object_meta("box-0000")["fit"]["settings"]["iters"] == 5
    g = ds.object_gaussians("box-0000")
    assert g.num == 200
    mesh = ds.object_mesh("box-0000")
    assert mesh.is_watertight and len(mesh.faces) > 1000
    for sid in ds.sequences():
        assert (
            len(ds.load_track(sid, "gt")) == 40
            and ds.has_track(sid, "noisy")
            and ds.has_track(sid, "tracker")
        )
    assert (out / "objects" / "box-0000" / "done").is_file()


def test_noise_pca_and_calibration(tiny):
    out, m = tiny
    ds = Dataset.open(out)
    noise = m["noise"]
    # the PCA is the train split's GT finger poses, all frames (refit independently)
    train = np.concatenate([ds.load_track(s).finger_pose for s in ds.sequences("train")])
    ref = PosePCA.fit(train, 24)
    pca = ds.pose_pca()
    assert pca.digest() == ref.digest() == noise["pca"]["digest"] == noise["paper"]["pca_digest"]
    assert pca.n_samples == 80
    # the written noisy tracks reach the target input MPJPE (recomputed from the files)
    errs = [np.linalg.norm(ds.load_track(s, "noisy").keypoints - ds.load_track(s).keypoints, axis=-1).mean()
            for s in ds.sequences()]  # fmt: skip
    achieved = 1e3 * float(np.mean(errs))
    assert abs(achieved - 23.0) <= 2.0, achieved
    assert achieved == pytest.approx(noise["achieved_mpjpe_mm"]["all"], rel=1e-5)
    assert noise["within_tolerance"] and abs(noise["calibration"]["mpjpe_mm"] - 23.0) < 0.05
    assert noise["paper"]["trans_std"] == 0.01 and noise["paper"]["rot_std"] == 0.05
    nominal = noise["nominal_pose_std_0.4_mpjpe_mm"]
    assert set(nominal) == {"raw", "whitened"} and all(v > 0 for v in nominal.values())
    # the recorded parameters and seed reproduce a noisy track bit for bit
    model = noise_from_dict(noise["paper"], pca)
    sid = ds.sequences("test")[0]
    again = apply_noise(ds.load_track(sid), model, m["sequences"][sid]["noise_seed"])
    np.testing.assert_array_equal(again.keypoints, ds.load_track(sid, "noisy").keypoints)
    assert m["sequences"][sid]["noise_seed"] == derive_seed(0, sid, "paper")


def test_resume_skips_finished_objects(tmp_path, calls):
    out = tmp_path / "ds"
    calls["fail"].add("torus-0000")  # a crash on the second object, as a killed build
    with pytest.raises(GshoiError, match="torus-0000"):
        build_dataset(out, TINY, families=FAMILIES, sequences_per_object=1, progress=False)
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "incomplete" and list(m["objects"]) == ["box-0000"] and "torus-0000" in m["failed"]
    assert calls["fit"] == ["box-0000", "torus-0000"]
    calls["fail"].clear()
    m = build_dataset(out, TINY, families=FAMILIES, sequences_per_object=1, progress=False)
    assert calls["fit"] == ["box-0000", "torus-0000", "torus-0000"]  # box was not rebuilt
    assert calls["grasps"] == ["box-0000", "torus-0000", "torus-0000"]
    assert m["status"] == "complete" and sorted(m["objects"]) == ["box-0000", "torus-0000"]
    assert m["timings"]["objects_skipped"] == 1 and m["timings"]["objects_built"] == 1
    assert len(m["sequences"]) == 2
    build_dataset(out, TINY, families=FAMILIES, sequences_per_object=1, progress=False)
    assert len(calls["fit"]) == 3  # nothing left to build
    with pytest.raises(GshoiError, match="other settings"):
        build_dataset(out, TINY, families=FAMILIES, sequences_per_object=2, progress=False)


def test_accept_filter_drops_grasps(tmp_path, calls):
    def factory(mesh, hand):
        state = {"n": 0}

        def accept(track):
            state["n"] += 1
            return {"success": state["n"] != 2}  # reject the second grasp of each object

        return accept

    m = build_dataset(tmp_path / "ds", TINY, families=["box"], sequences_per_object=3, progress=False,
                      accept_factory=factory)  # fmt: skip
    assert len(m["sequences"]) == 2 and m["objects"]["box-0000"]["n_sequences"] == 2
    assert m["sim_filter"].endswith("factory")


# -- the contact sheet ------------------------------------------------------------------------------
def test_contact_sheet(tiny, tmp_path):
    from PIL import Image

    from gshoi.data.contact_sheet import render_contact_sheet

    out, _ = tiny
    res = render_contact_sheet(out, tmp_path / "sheet.png", objects=2, per_object=2, size=96)
    img = np.asarray(Image.open(res["path"]).convert("RGB"))
    assert img.shape == (2 * 96, 2 * 2 * 96, 3) and res["objects"] == ["box-0000", "torus-0000"]
    bg = np.round(np.array([0.93, 0.94, 0.96]) * 255)
    cells = img.reshape(2, 96, 4, 96, 3).transpose(0, 2, 1, 3, 4)[:, :, 16:]  # skip the caption strip
    covered = (np.abs(cells.astype(float) - bg).sum(-1) > 8).mean((2, 3))
    assert (covered > 0.05).all(), covered
    # GT and noisy cells of a grasp share the camera but not the hand
    assert np.abs(cells[:, 0].astype(int) - cells[:, 1].astype(int)).sum() > 0
    # skin-tone pixels (GT hand) exist in the GT cells
    skin = np.abs(cells[:, 0].astype(float) - np.array([0.88, 0.72, 0.62]) * 255).sum(-1) < 150
    assert skin.any()


def test_pick_objects_spreads_over_splits_and_families(tmp_path):
    from gshoi.data.contact_sheet import pick_objects

    fams = [f"fam{i:02d}" for i in range(16)]
    objs = {f"{f}-{k:04d}": {"family": f, "split": "test" if f in ("fam03", "fam09") else "train"}
            for f in fams for k in range(2)}  # fmt: skip
    seqs = {f"{o}_g00": {"object": o, "split": e["split"]} for o, e in objs.items() if o != "fam05-0000"}
    ds = Dataset(tmp_path, {"objects": objs, "sequences": seqs})
    picked = pick_objects(ds, 8)
    fam_of = [objs[o]["family"] for o in picked]
    assert len(picked) == 8 and len(set(fam_of)) == 8
    assert 1 <= sum(objs[o]["split"] == "test" for o in picked) <= 2
    assert len(pick_objects(ds, 40)) == 31  # every object with a sequence, each once
    assert pick_objects(ds, 3, split="test") == ["fam03-0000", "fam09-0000", "fam03-0001"]


# -- the CLI ----------------------------------------------------------------------------------------
def _parser():
    from gshoi.cli.dataset import register

    p = argparse.ArgumentParser()
    register(p.add_subparsers(dest="cmd", required=True))
    return p


def _run(argv):
    args = _parser().parse_args(argv)
    return args.func(args)


def test_cli_errors(tmp_path):
    v1 = ["--synth", "v1", "--no-sim-filter"]
    with pytest.raises(GshoiError, match="unknown object families"):
        _run(["dataset", "make", "--out", str(tmp_path / "a"), "--families", "mug,teapot", *v1])
    other = tmp_path / "b"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(GshoiError, match="not a gshoi dataset"):
        _run(["dataset", "make", "--out", str(other), "--families", "mug", *v1])
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    (meshes / "broken.obj").write_text("this is not an obj file\n")
    with pytest.raises(GshoiError):
        _run(["dataset", "make", "--out", str(tmp_path / "c"), "--meshes", str(meshes), *v1])
    with pytest.raises(GshoiError, match="unknown preset"):
        _run(["dataset", "make", "--out", str(tmp_path / "d"), "--preset", "huge", *v1])
    with pytest.raises(GshoiError, match="is missing"):
        _run(["dataset", "show", str(tmp_path / "b"), "--out", str(tmp_path / "x.png")])
    assert not (tmp_path / "a").exists() or not any((tmp_path / "a").iterdir())


def test_cli_make_and_show(tmp_path, calls, capsys):
    out = tmp_path / "ds"
    preset = str(_tiny_yaml(tmp_path))
    rc = _run(["dataset", "make", "--out", str(out), "--preset", preset, "--families", "box", "torus",
               "--sequences-per-object", "1", "--no-sim-filter", "--quiet", "--seed", "3"])  # fmt: skip
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["objects"] == {"train": 1, "val": 0, "test": 1} and summary["sequences"]["test"] == 1
    m = json.loads((out / "manifest.json").read_text())
    assert m["seed"] == 3 and sorted(m["objects"]) == ["box-3000", "torus-3000"]
    assert _run(["dataset", "show", str(out), "--out", str(tmp_path / "s.png"), "--size", "64"]) == 0
    assert (tmp_path / "s.png").is_file()


def _tiny_yaml(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


@pytest.mark.slow
def test_parallel_build_matches_serial(tmp_path, monkeypatch):
    """Worker processes (forkserver) give the same dataset as the in-process build."""
    # the workers import the stand-in by name (pytest puts tests/ on sys.path; children inherit it)
    monkeypatch.setattr(build, "GRASP_FN", f"{__name__}:standin_grasps")
    kw = {"families": ["box", "torus"], "sequences_per_object": 1, "progress": False}
    a = build_dataset(tmp_path / "serial", TINY, workers=1, **kw)
    b = build_dataset(tmp_path / "parallel", TINY, workers=2, **kw)
    assert a["timings"]["workers"] == 1 and b["timings"]["workers"] == 2
    assert a["splits"] == b["splits"] and a["noise"]["paper"] == b["noise"]["paper"]
    for sid in a["sequences"]:
        for name in ("gt", "noisy"):
            ka = PoseTrack.load(tmp_path / "serial" / "sequences" / sid / f"{name}.npz").keypoints
            kb = PoseTrack.load(tmp_path / "parallel" / "sequences" / sid / f"{name}.npz").keypoints
            np.testing.assert_array_equal(ka, kb)


def test_shipped_v2_power_preset_file_loads():
    """configs/benchmark_v2_power.yaml (the README's v2 table) is a valid preset over small."""
    cfg = load_preset(REPO_ROOT / "configs" / "benchmark_v2_power.yaml")
    assert cfg["synth"] == "sim" and cfg["grasp_kinds"] == ["power"]
    assert cfg["instances_per_family"] == 3 and len(cfg["families"]) == 7
    assert cfg["splits"]["held_out_families"] == ["bottle"]
