"""Retargeting settings (RetargetConfig.from_yaml) from elsewhere: fuzzed files give finite settings or
are refused naming the file and the setting."""

from __future__ import annotations

import yaml

from gshoi.testing import fuzz
from hardware.retarget import RetargetConfig


def _seeds() -> list[fuzz.Sample]:
    d = RetargetConfig().to_dict()
    nested = {"retarget": dict(d, scale=[1.2, 1.3, 1.3, 1.0], joint_limits={"if_mcp": [-0.2, 1.0]})}
    return [
        fuzz.Sample({"rt.yaml": yaml.safe_dump(d).encode()}, "rt.yaml", "seed defaults"),
        fuzz.Sample({"teleop.yaml": yaml.safe_dump(nested).encode()}, "teleop.yaml", "seed nested"),
    ]


def test_fuzzed_retarget_configs_load_or_are_refused_by_name():
    target = fuzz.Target("retarget_config", RetargetConfig.from_yaml, _seeds, fuzz.finite_tree)
    fuzz.assert_clean(target, 150, seed=0)
