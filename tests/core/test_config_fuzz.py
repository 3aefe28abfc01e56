"""gshoi.config against hostile YAML: every reader of a YAML config (read_yaml, update_dataclass)
refuses alias bombs, cycles, deep nesting, NaN/Inf and absurd numbers by name, and never lets
another exception type out. The YAML loaders of sim and hardware are fuzzed in their own tests."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from gshoi.config import check_object_graph, read_yaml, short_repr, update_dataclass
from gshoi.errors import FileFormatError
from gshoi.testing import fuzz


@dataclass
class Inner:
    gain: float = 1.0
    limits: tuple[float, float] = (0.0, 1.0)
    table: dict[str, tuple[float, float, float]] = field(default_factory=lambda: {"mcp": (1.0, 2.0, 3.0)})


@dataclass
class Settings:
    name: str = "x"
    steps: int = 10
    enabled: bool = True
    cache: str | None = None
    inner: Inner = field(default_factory=Inner)
    tags: tuple[str, ...] = ()


def _load(path):
    return update_dataclass(Settings(), read_yaml(path, "test config"), str(path))


SEEDS = [
    {"name": "hand", "steps": 3, "inner": {"gain": 2.5, "limits": [-1, 1], "table": {"mcp": [4, 5, 6]}}},
    {"tags": ["a", "b"], "cache": None, "enabled": False},
]


def test_fuzzed_configs_load_or_are_refused_by_name():
    seeds = [
        fuzz.Sample({f"c{i}.yaml": yaml.safe_dump(d).encode()}, f"c{i}.yaml", f"seed {i}")
        for i, d in enumerate(SEEDS)
    ]
    fuzz.assert_clean(fuzz.Target("test_config", _load, lambda: seeds, fuzz.finite_tree), 150, seed=0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("steps: .inf\n", r"steps = inf is not an integer"),  # was OverflowError
        ("steps: .nan\n", r"steps = nan is not an integer"),  # was ValueError
        ("inner: {gain: .nan}\n", r"inner\.gain = nan is not a finite number"),
        ("inner: {gain: -.inf}\n", r"inner\.gain = -inf is not a finite number"),
        ("steps: " + "9" * 5000 + "\n", r"not a readable test config YAML file"),  # int() digit limit
        ("name: " + "[" * 5000 + "]" * 5000 + "\n", r"not a readable test config YAML file"),
        ("a: &a [*a]\n", r"a\[0\]: the test config YAML file holds a container that contains itself"),
        ("inner: {table: {pip: [1, 2, 3]}}\n", r"unknown key inner\.table\.pip"),
        ("? [1, 2]\n: 3\n", r"not a readable test config YAML file"),
    ],
)
def test_hostile_values_are_refused_naming_the_field(tmp_path, text, match):
    (tmp_path / "c.yaml").write_bytes(text.encode())
    with pytest.raises(FileFormatError, match=rf"c\.yaml: {match}"):
        _load(tmp_path / "c.yaml")


def test_alias_bombs_are_refused_quickly_naming_the_place(tmp_path):
    lines = ["x0: &x0 [a, a, a, a, a, a, a, a, a]"]
    lines += [f"x{i}: &x{i} [{', '.join([f'*x{i - 1}'] * 9)}]" for i in range(1, 10)]
    (tmp_path / "b.yaml").write_text("\n".join(lines) + "\n")
    t = time.perf_counter()
    with pytest.raises(FileFormatError, match=r"b\.yaml: x\d.*shared references \(aliases\) expand it"):
        _load(tmp_path / "b.yaml")
    assert time.perf_counter() - t < 1.0


def test_short_repr_bounds_any_value():
    x: list = ["lol"] * 9
    for _ in range(9):
        x = [x] * 9
    assert len(short_repr(x)) < 200 and len(short_repr("y" * 10**6)) < 100


def test_check_object_graph_accepts_ordinary_sharing():
    shared = {"a": 1.0}
    check_object_graph({"x": shared, "y": shared, "z": [shared] * 3}, "f", max_items=100)


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=5))
_containers = lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=4)  # noqa: E731
_values = st.recursive(_scalars, _containers, max_leaves=12)
_keys = st.sampled_from(["name", "steps", "enabled", "cache", "inner", "tags", "other"])


@settings(max_examples=150, deadline=None, derandomize=True, database=None)
@given(data=st.dictionaries(_keys, _values, max_size=4))
def test_any_mapping_either_fills_the_dataclass_with_finite_values_or_is_refused(data):
    try:
        s = update_dataclass(Settings(), data, "overrides")
    except FileFormatError as exc:
        assert str(exc).startswith("overrides: ")
        return
    fuzz.finite_tree(s)
    assert isinstance(s.steps, int) and isinstance(s.inner.gain, float) and math.isfinite(s.inner.gain)
