"""The benchmark's dataset presets (docs/dataset.md "Presets"): the embedded defaults, mirrored in
``configs/benchmark.yaml`` (a test keeps them equal), and :func:`load_preset`, which resolves a
name, a YAML file or a dict (``base:`` + overrides) and checks every field against the defaults.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gshoi.config import finite_number, short_repr
from gshoi.errors import FileFormatError, GshoiError

__all__ = ["PRESETS", "SIM_GRASP_KINDS", "SYNTHS", "load_preset"]

# fmt: off
_SPLITS = {"held_out_families": ["bottle", "can"], "test_instances_per_family": 0,
           "val_instances_per_family": 0, "user_test_fraction": 0.25}
_NOISE = {
    "trans_std": 0.01, "rot_std": 0.05,  # m, rad (fixed, as the paper)
    "pose_unit": "raw",  # what the pose std multiplies (see PaperNoise)
    "pose_std": None,  # None: calibrate to target_mpjpe_mm; a number: use it as is
    "target_mpjpe_mm": 23.0, "tolerance_mm": 2.0, "pca_components": 24, "calibration_frames": 1000,
    "tracker": True,  # also write tracker.npz (TrackerNoise, its magnitudes scaled to the target below)
    "tracker_target_mpjpe_mm": 17.5, "tracker_tolerance_mm": 2.5,
    "tracker_occlusion": True,  # larger errors on fingers the object hides (TrackerNoise.camera)
}
# frames / fps: synth v1 only (sim sequences are the synthesiser's ~90 frames at 30 fps).
_COMMON = {"families": "all", "synth": "sim", "frames": 40, "fps": 30.0, "grasp_kinds": None,
           "max_attempts": None, "splits": _SPLITS, "noise": _NOISE}
#: Embedded presets (configs/ is not package data); configs/benchmark.yaml mirrors them.
PRESETS: dict[str, dict[str, Any]] = {
    "small": {**_COMMON,
              "description": "every family once, 3 grasps requested each (kinds rotating), light fits",
              "instances_per_family": 1, "sequences_per_object": 3,
              "fit": {"num_gaussians": 1500, "iters": 100, "image_size": 64, "views": 24}},
    "full": {**_COMMON,
             "description": "16 families x 8 instances x 12 grasps requested, fuller fits, a val split",
             "instances_per_family": 8, "sequences_per_object": 12,
             "fit": {"num_gaussians": 2000, "iters": 150, "image_size": 64, "views": 32},
             "splits": {**_SPLITS, "test_instances_per_family": 1, "val_instances_per_family": 1}},
}
# fmt: on
#: The preset's ``synth`` values: grasps closed in MuJoCo (injected) or the v1 synthesiser.
SYNTHS = ("sim", "v1")
#: ``synth: sim``'s kinds when ``grasp_kinds`` is null (sim.synth.templates.GRASP_KINDS; a test
#: keeps them equal). Object k of the plan starts its kind schedule at kind k mod 5, so that a
#: preset with few sequences per object still covers every kind.
SIM_GRASP_KINDS = ("power", "precision", "pinch", "lateral", "hook")


# -- presets ----------------------------------------------------------------------------------
def _merge(base: dict, over: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if not isinstance(k, str) or k not in base:
            raise FileFormatError(f"{where}: unknown preset field {short_repr(k)}; known: {sorted(base)}")
        if isinstance(base[k], dict) and v is not None and not isinstance(v, dict):
            raise FileFormatError(f"{where}: preset field {k!r} must be a mapping, got {short_repr(v)}")
        out[k] = _merge(base[k], v, f"{where}.{k}") if isinstance(base[k], dict) and v is not None else v
    return out


#: Preset fields whose values are not of their default's type: field → (allowed check, what it must be).
_PRESET_SPECIAL: dict[str, tuple[Callable[[Any], bool], str]] = {
    "families": (lambda v: v == "all" or _str_list(v), "'all' or a list of family names"),
    "grasp_kinds": (lambda v: v is None or _str_list(v), "null or a list of grasp kinds"),
    "noise.pose_std": (lambda v: v is None or (_number(v) and v >= 0), "null or a number ≥ 0"),
    "synth": (lambda v: v in SYNTHS, f"one of {', '.join(SYNTHS)}"),
    "max_attempts": (lambda v: v is None or (_integer(v) and v >= 1), "null or an integer ≥ 1"),
    "fps": (lambda v: _number(v) and v > 0, "a positive number"),
    "frames": (lambda v: _integer(v) and v >= 1, "an integer ≥ 1"),
    "sequences_per_object": (lambda v: _integer(v) and v >= 1, "an integer ≥ 1"),
    "splits.user_test_fraction": (lambda v: _number(v) and 0 <= v <= 1, "a number in [0, 1]"),
}


def _number(v: Any) -> bool:
    return finite_number(v)


def _integer(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _str_list(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def _check_preset(cfg: dict, base: dict, where: str, prefix: str = "") -> None:
    """Every field of a merged preset has its default's type (numbers finite, counts ≥ 0)."""
    for k, default in base.items():
        key = f"{prefix}{k}"
        v = cfg.get(k)
        if key in _PRESET_SPECIAL:
            ok, what = _PRESET_SPECIAL[key]
        elif isinstance(default, dict):
            if not isinstance(v, dict):
                raise FileFormatError(f"{where}: preset field {key!r} must be a mapping, got {short_repr(v)}")
            _check_preset(v, default, where, key + ".")
            continue
        elif isinstance(default, bool):
            ok, what = (lambda x: isinstance(x, bool)), "true or false"
        elif isinstance(default, int):
            ok, what = (lambda x: _integer(x) and x >= 0), "an integer ≥ 0"
        elif isinstance(default, float):
            ok, what = (lambda x: _number(x) and x >= 0), "a finite number ≥ 0"
        elif isinstance(default, str):
            ok, what = (lambda x: isinstance(x, str)), "a string"
        elif isinstance(default, list):
            ok, what = _str_list, "a list of names"
        else:
            continue
        if not ok(v):
            raise FileFormatError(f"{where}: preset field {key!r} = {short_repr(v)} must be {what}")


def load_preset(preset: str | Path | dict) -> dict[str, Any]:
    """A resolved preset: a name of :data:`PRESETS`, a YAML file or a dict (``base:`` + overrides).

    Overrides are checked field by field against the defaults' types (FileFormatError naming
    the file and the field, e.g. ``fit.iters``).
    """
    if isinstance(preset, dict):
        over, where = dict(preset), "preset"
    elif str(preset) in PRESETS:
        return {"name": str(preset), **copy.deepcopy(PRESETS[str(preset)])}
    else:
        path = Path(preset)
        if path.suffix.lower() not in (".yaml", ".yml") or not path.is_file():
            raise GshoiError(f"unknown preset {str(preset)!r}: use one of {sorted(PRESETS)} or a YAML file")
        from gshoi.config import read_yaml

        over = read_yaml(path, "dataset preset")
        where = str(path)
    base = over.pop("base", "small")
    if not isinstance(base, str) or base not in PRESETS:
        raise FileFormatError(f"{where}: 'base' must be one of {sorted(PRESETS)}, got {short_repr(base)}")
    name = over.pop("name", f"{base}+custom")
    if not isinstance(name, str):
        raise FileFormatError(f"{where}: 'name' must be a string, got {short_repr(name)}")
    for k in over:
        if not isinstance(k, str):
            raise FileFormatError(f"{where}: preset field names must be strings, got {short_repr(k)}")
    merged = _merge(PRESETS[base], over, where)
    _check_preset(merged, PRESETS[base], where)
    return {"name": name, **merged}
