"""Robot-hand kinematics YAML (load_robot_spec) from elsewhere: fuzzed copies of the LEAP hand's file
load with finite geometry or are refused naming the file and the field."""

from __future__ import annotations

import pytest
from helpers import REPO_ROOT

from gshoi.errors import FileFormatError
from gshoi.testing import fuzz
from hardware.robots.chain import load_robot_spec

LEAP = REPO_ROOT / "hardware" / "robots" / "leap_hand.yaml"


def test_fuzzed_robot_specs_load_or_are_refused_by_name():
    target = fuzz.Target("robot_spec", load_robot_spec, fuzz.file_seeds([LEAP]), fuzz.finite_tree)
    fuzz.assert_clean(target, 120, seed=0)


def _chain(**joint) -> str:
    j = {"name": "j0", "offset": [0, 0, 0], "axis": [0, 0, 1], "limits": [-1, 1], **joint}
    return "chains:\n  index:\n    joints:\n      - " + str(j).replace("'", "") + "\n    tip: [0, 0.01, 0]\n"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("units: [mm]\n" + _chain(), r"field 'units' must be one of"),  # was a bare TypeError
        (_chain(limits=["a", 1]), r"chains\.index\.joints\[0\]\.limits\[0\]: expected a finite number"),
        (_chain(limits=[-1e400, 1]), r"joints\[0\]\.limits\[0\]: expected a finite number"),
        (_chain(axis=[1e308, 1e308, 0]), r"joints\[0\]\.axis: expected 3 finite numbers"),
        (_chain(name=[1, 2]), r"joints\[0\]\.name: expected a string"),
    ],
)
def test_bad_fields_are_refused_naming_them(tmp_path, text, match):
    (tmp_path / "r.yaml").write_text(text)
    with pytest.raises(FileFormatError, match=rf"r\.yaml: (chains\.index\.)?{match}"):
        load_robot_spec(tmp_path / "r.yaml")
