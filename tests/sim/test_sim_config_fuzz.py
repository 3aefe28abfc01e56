"""sim.config.load_config on hostile YAML: fuzzed copies of configs/sim.yaml load as finite settings or
are refused naming the file and the setting."""

from __future__ import annotations

import pytest
from helpers import REPO_ROOT

from gshoi.errors import FileFormatError
from gshoi.testing import fuzz
from sim.config import load_config

SIM_YAML = REPO_ROOT / "configs" / "sim.yaml"


def test_fuzzed_sim_configs_load_or_are_refused_by_name():
    target = fuzz.Target("sim_config", load_config, fuzz.file_seeds([SIM_YAML]), fuzz.finite_tree)
    fuzz.assert_clean(target, 150, seed=0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("physics: {iterations: .inf}", r"physics\.iterations = inf is not an integer"),
        ("stability: {duration_s: .nan}", r"stability\.duration_s = nan is not a finite number"),
        ("physics: {solref: [0.01, .inf]}", r"physics\.solref\[1\] = inf is not a finite number"),
        ("hand: {kp: {mcp: [1, 2, .nan]}}", r"hand\.kp\.mcp\[2\] = nan is not a finite number"),
    ],
)
def test_non_finite_settings_are_refused_by_name(tmp_path, text, match):
    (tmp_path / "s.yaml").write_text(text + "\n")
    with pytest.raises(FileFormatError, match=rf"s\.yaml: {match}"):
        load_config(tmp_path / "s.yaml")
