"""gshoi.config: the one YAML reader and YAML-to-dataclass loader."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from gshoi.config import dataclass_from_dict, load_dataclass, read_yaml, update_dataclass
from gshoi.errors import FileFormatError, MissingFileError


@dataclass
class Inner:
    gain: float = 1.0
    limits: tuple[float, float] = (0.0, 1.0)
    table: dict[str, tuple[float, float, float]] = field(default_factory=lambda: {"mcp": (1.0, 2.0, 3.0)})


@dataclass
class Outer:
    name: str = "x"
    steps: int = 10
    enabled: bool = True
    cache: str | None = None
    inner: Inner = field(default_factory=Inner)
    tags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ValueError("steps must be >= 0")


def test_round_trip_of_every_field_kind():
    data = {
        "name": "hand",
        "steps": 3,
        "enabled": False,
        "cache": "/tmp/c",
        "inner": {"gain": 2, "limits": [-1, 1], "table": {"mcp": [4, 5, 6]}},
        "tags": ["a", "b", "c"],
    }
    cfg = dataclass_from_dict(Outer, data, "test")
    assert cfg == Outer(
        "hand", 3, False, "/tmp/c", Inner(2.0, (-1.0, 1.0), {"mcp": (4.0, 5.0, 6.0)}), ("a", "b", "c")
    )
    assert isinstance(cfg.inner.gain, float) and isinstance(cfg.inner.limits[0], float)
    # A partial update leaves the rest at its defaults.
    part = dataclass_from_dict(Outer, {"inner": {"gain": 0.5}}, "test")
    assert part.inner.limits == (0.0, 1.0) and part.steps == 10


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"stepz": 1}, "unknown setting 'stepz'"),
        ({"inner": {"gian": 1}}, "unknown setting 'inner.gian'"),
        ({"inner": {"table": {"pip": [1, 2, 3]}}}, "unknown key inner.table.pip"),
        ({"steps": 1.5}, "steps = 1.5 is not an integer"),
        ({"steps": True}, "is not an integer"),
        ({"enabled": "yes"}, "enabled = 'yes' is not true or false"),
        ({"inner": {"gain": "fast"}}, "inner.gain = 'fast' is not a number"),
        ({"inner": {"limits": [1, 2, 3]}}, "inner.limits = [1, 2, 3] is not a list of 2 values"),
        ({"inner": {"table": {"mcp": [1, 2]}}}, "is not a list of 3 values"),
        ({"inner": 3}, "inner must be a mapping"),
        ({"steps": -1}, "steps must be >= 0"),
        ({"name": None}, "is not allowed to be empty"),
    ],
)
def test_errors_name_the_source_and_the_field(data, message):
    with pytest.raises(FileFormatError, match=r"^cfg\.yaml: ") as exc:
        dataclass_from_dict(Outer, data, "cfg.yaml")
    assert message in str(exc.value)


def test_update_in_place_returns_the_same_object():
    cfg = Outer()
    assert update_dataclass(cfg, {"steps": 4}, "o") is cfg and cfg.steps == 4


def test_read_yaml_errors(tmp_path):
    with pytest.raises(MissingFileError, match=r"servo config .*missing\.yaml does not exist \(see configs"):
        read_yaml(tmp_path / "missing.yaml", "servo config", hint="see configs/leap_hand.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(FileFormatError, match=r"bad\.yaml: not a readable preset YAML file"):
        read_yaml(bad, "preset")
    lst = tmp_path / "list.yaml"
    lst.write_text("- 1\n- 2\n")
    with pytest.raises(FileFormatError, match="must hold a mapping, got list"):
        read_yaml(lst, "preset")
    assert read_yaml(lst, "preset", mapping=False) == [1, 2]
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert read_yaml(empty, "preset") == {}
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00garbage\x80")
    with pytest.raises(FileFormatError):
        read_yaml(binary, "preset")


def test_load_dataclass_reads_a_section(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("outer:\n  steps: 7\n  inner: {gain: 3}\n")
    cfg = load_dataclass(Outer, p, "test config", section="outer")
    assert cfg.steps == 7 and cfg.inner.gain == 3.0
