"""Servo-hand YAML files (load_servo_config) from elsewhere: fuzzed copies of the shipped configs load
as finite, valid hands or are refused naming the file and the key."""

from __future__ import annotations

import pytest
from helpers import REPO_ROOT

from gshoi.testing import fuzz
from hardware.servo.config import ConfigError, load_servo_config

CONFIGS = [REPO_ROOT / "configs" / "leap_hand.yaml", REPO_ROOT / "configs" / "dynamixel_generic_hand.yaml"]


def test_fuzzed_servo_configs_load_or_are_refused_by_name():
    target = fuzz.Target("servo_config", load_servo_config, fuzz.file_seeds(CONFIGS), fuzz.finite_tree)
    fuzz.assert_clean(target, 150, seed=0)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("d: 0}", "d: -.inf}", r"gains\.d: expected a finite number"),  # was a bare OverflowError
        ("d_gain: 100", "d_gain: .inf", r"joints\[5\]\.d_gain: expected a finite number"),
        (
            "baudrate: 1000000",
            "baudrate: .nan",
            r"baudrate: expected a finite number",
        ),  # was "cannot convert"
        ("port: /dev/ttyUSB0", "port: [1, 2]", r"port: expected a name"),
    ],
)
def test_non_finite_and_mistyped_values_are_refused_by_key(tmp_path, old, new, match):
    text = CONFIGS[1].read_text()
    assert old in text
    (tmp_path / "h.yaml").write_text(text.replace(old, new, 1))
    with pytest.raises(ConfigError, match=rf"h\.yaml: {match}"):
        load_servo_config(tmp_path / "h.yaml")


def test_a_range_wider_than_a_turn_names_both_limits(tmp_path):
    (tmp_path / "w.yaml").write_text("joints:\n  - {name: a, id: 1, lower: -100, upper: 100}\n")
    with pytest.raises(
        ConfigError, match=r"w\.yaml: joints\[0\]: lower…upper = -100…100 is wider than one turn"
    ):
        load_servo_config(tmp_path / "w.yaml")
