"""Dataset manifests (Dataset.open) and dataset presets (load_preset) from elsewhere: fuzzed and
mutated files are used or refused naming the file and the field."""

from __future__ import annotations

import json
import time

import pytest
import yaml

from gshoi.data.build import PRESETS, load_preset
from gshoi.data.dataset import Dataset
from gshoi.errors import FileFormatError
from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import dataset_samples, dataset_target, preset_target


@pytest.fixture(scope="module")
def manifest() -> dict:
    return json.loads(dataset_samples()[0].files["manifest.json"])


def _write(tmp_path, manifest: dict):
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    return tmp_path


def test_fuzzed_manifests_open_or_are_refused_by_name():
    fuzz.assert_clean(dataset_target(), 150, seed=0)


def test_fuzzed_presets_load_or_are_refused_by_name():
    fuzz.assert_clean(preset_target(), 150, seed=0)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (
            lambda m: m["sequences"]["s0"].update(object="nope"),
            r"sequences\.s0\.object = 'nope' is not an object id",
        ),
        (lambda m: m["sequences"].update(s1=None), r"sequences\.s1 must be an object"),
        (
            lambda m: m["objects"]["box-0"].update(split=float("nan")),
            r"objects\.box-0\.split = nan must be one of",
        ),
        (
            lambda m: m["objects"].update({"../x": {"split": "train"}}),
            r"objects id '\.\./x' is not a valid name",
        ),
        (lambda m: m.update(version=[1]), r"'version' must be an integer"),
        (lambda m: m.update(timings=1e30), r"'timings' must be an object"),
        (lambda m: m["sequences"]["s2"].update(frames=-3), r"sequences\.s2\.frames = -3 must be a positive"),
    ],
)
def test_bad_manifest_entries_are_refused_naming_the_field(tmp_path, manifest, edit, match):
    m = json.loads(json.dumps(manifest))
    edit(m)
    with pytest.raises(FileFormatError, match=rf"manifest\.json: {match}"):
        Dataset.open(_write(tmp_path, m))


def test_a_valid_manifest_opens_with_its_splits(tmp_path, manifest):
    ds = Dataset.open(_write(tmp_path, manifest))
    assert (
        ds.objects("test") == ["mug-0"]
        and ds.sequences("train") == ["s0", "s1"]
        and ds.object_of("s2") == "box-1"
    )


def test_deeply_nested_json_is_refused_not_a_recursion_error(tmp_path, manifest):
    text = json.dumps(manifest).replace('"preset": "small"', '"preset": ' + "[" * 100_000 + "]" * 100_000)
    (tmp_path / "manifest.json").write_text(text)
    with pytest.raises(FileFormatError, match=r"manifest\.json: not valid JSON"):
        Dataset.open(tmp_path)


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ({"frames": "forty"}, r"preset field 'frames' = 'forty' must be an integer ≥ 1"),
        ({"fit": {"iters": 1.5}}, r"preset field 'fit\.iters' = 1\.5 must be an integer ≥ 0"),
        ({"fps": float("inf")}, r"preset field 'fps' = inf must be a positive number"),
        ({"noise": {"pose_std": "big"}}, r"preset field 'noise\.pose_std' = 'big' must be null or a number"),
        ({"fit": 5}, r"preset field 'fit' must be a mapping"),
        ({"base": ["small"]}, r"'base' must be one of"),
        ({"families": [1, 2]}, r"preset field 'families' = \[1, 2\] must be 'all' or a list of family names"),
    ],
)
def test_bad_preset_fields_are_refused_naming_the_field(tmp_path, doc, match):
    (tmp_path / "p.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(FileFormatError, match=rf"p\.yaml: {match}"):
        load_preset(tmp_path / "p.yaml")


def test_an_alias_bomb_preset_is_refused_quickly(tmp_path):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    (tmp_path / "bomb.yaml").write_text("\n".join(lines) + "\ndescription: *a9\n")
    t = time.perf_counter()
    with pytest.raises(FileFormatError, match=r"bomb\.yaml: description.*expand it to more than"):
        load_preset(tmp_path / "bomb.yaml")
    assert time.perf_counter() - t < 1.0


def test_every_shipped_preset_round_trips_through_a_file(tmp_path):
    for name, preset in PRESETS.items():
        (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump({"base": name, **preset}))
        assert load_preset(tmp_path / f"{name}.yaml") == {"name": f"{name}+custom", **preset}
