"""HID glove layouts (load_hid_layout) from elsewhere: fuzzed copies of the example layout load with
finite values or are refused naming the file and the field."""

from __future__ import annotations

import pytest
from helpers import REPO_ROOT

from gshoi.errors import FileFormatError
from gshoi.testing import fuzz
from hardware.trackers.hid_glove import load_hid_layout

EXAMPLE = REPO_ROOT / "configs" / "hid_glove_example.yaml"


def test_fuzzed_hid_layouts_load_or_are_refused_by_name():
    target = fuzz.Target("hid_layout", load_hid_layout, fuzz.file_seeds([EXAMPLE]), fuzz.finite_tree)
    fuzz.assert_clean(target, 150, seed=0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("report_length: [16]", r"report_length: expected an integer in \[1, 4096\]"),
        ("report_length: -1", r"report_length: expected an integer"),
        (
            "report_length: 16\nvalues: [{name: a, offset: '3', type: u8}]",
            r"values\[0\]\.offset: expected an integer",
        ),
        (
            "report_length: 16\nvalues: [{name: a, offset: 1, type: u8, scale: .nan}]",
            r"values\[0\]\.scale: expected a finite",
        ),
        (
            "report_length: 16\nvalues: [{name: a, offset: 1, type: u8, max: 'nan'}]",
            r"values\[0\]\.max: expected a finite",
        ),
        ("report_length: 16\nvalues: [7]", r"values\[0\]: expected a mapping, got 7"),
        (
            "report_length: 16\nvalues: []\ndrives: []\ncoupling: {mcp_max_deg: .inf}",
            r"coupling\.mcp_max_deg: expected",
        ),
    ],
)
def test_bad_fields_are_refused_naming_them(tmp_path, text, match):
    (tmp_path / "l.yaml").write_text(text + "\n")
    with pytest.raises(FileFormatError, match=rf"l\.yaml: {match}"):
        load_hid_layout(tmp_path / "l.yaml")
