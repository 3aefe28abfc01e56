"""Loader reliability: every file loader against generated and mutated inputs; prints one JSON object.

    python bench/reliability_loaders.py [--quick] [--seed S] [--only NAME ...]

Each loader gets 1,000 inputs (``--quick``: 150, about what the tests run) from its seeds and the
mutators of :mod:`gshoi.testing.fuzz`: truncation, bit flips, header edits, NaN/Inf/1e30,
wrong dtypes and shapes, object arrays, zip and alias bombs, empty files. Every input must end
``ok`` (valid, finite data) or ``refused`` (a GshoiError naming the file and field, never
advising unsafe loading); anything else (another exception, a timeout, a numpy
RuntimeWarning, a peak allocation above max(64 MiB, 50 × the file's size)) is a failure.

Per loader: ``{inputs, ok, refused, failures, worst_peak_alloc_ratio, slowest_s, ...}``. The
core's targets are :mod:`gshoi.testing.fuzz_targets`; those of ``sim`` and ``hardware`` are wired
here (and in their tests) with :func:`gshoi.testing.fuzz.file_seeds`. MANO seeds come from
``tests/synthetic_mano.py`` (the real files are licensed).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import torch

# Run as a script, bench/ is first on sys.path and bench/hardware.py, bench/sim.py would shadow the packages.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gshoi.testing import fuzz
from gshoi.testing import fuzz_targets as ft
from gshoi.versions import with_versions

ROOT = Path(__file__).resolve().parents[1]
FULL, QUICK = 1000, 150
#: The keys the lead's bench/reliability.py merges.
COUNTS = ("inputs", "ok", "refused", "failures", "worst_peak_alloc_ratio", "slowest_s")


def _retarget_seeds() -> list[fuzz.Sample]:
    import yaml

    from hardware.retarget import RetargetConfig

    d = RetargetConfig().to_dict()
    d2 = dict(d, scale=[1.2, 1.3, 1.3, 1.0], joint_limits={"if_mcp": [-0.2, 1.0]}, filter_alpha=1.0)
    return [
        fuzz.Sample({"retarget.yaml": yaml.safe_dump(d).encode()}, "retarget.yaml", "seed defaults"),
        fuzz.Sample({"teleop.yaml": yaml.safe_dump({"retarget": d2}).encode()}, "teleop.yaml", "seed nested"),
    ]


def targets() -> dict[str, fuzz.Target]:
    """Every loader of the three packages, by name."""
    sys.path.insert(0, str(ROOT / "tests"))
    import synthetic_mano

    from gshoi.hand.mano import ManoHand
    from hardware.retarget import RetargetConfig
    from hardware.robots.chain import load_robot_spec
    from hardware.servo.config import load_servo_config
    from hardware.trackers.hid_glove import load_hid_layout
    from hardware.trackers.replay import ReplayTracker
    from sim.config import load_config

    model = synthetic_mano.make_model(0)
    cfg = ROOT / "configs"
    out = [
        ft.ply_target([ROOT / "tests" / "data" / "gaussians" / "train-64.ply"]),
        ft.pose_track_target(),
        ft.recording_target(),
        ft.dataset_target(),
        ft.preset_target(),
        ft.checkpoint_target(),
        ft.mano_target([model, synthetic_mano.mirror_model(model)]),
        ft.mano_sequence_target(ManoHand(model, side="right")),
        fuzz.Target("sim_config", load_config, fuzz.file_seeds([cfg / "sim.yaml"]), fuzz.finite_tree),
        fuzz.Target(
            "servo_config",
            load_servo_config,
            fuzz.file_seeds([cfg / "leap_hand.yaml", cfg / "dynamixel_generic_hand.yaml"]),
            fuzz.finite_tree,
        ),
        fuzz.Target(
            "hid_layout", load_hid_layout, fuzz.file_seeds([cfg / "hid_glove_example.yaml"]), fuzz.finite_tree
        ),
        fuzz.Target(
            "robot_spec",
            load_robot_spec,
            fuzz.file_seeds([ROOT / "hardware" / "robots" / "leap_hand.yaml"]),
            fuzz.finite_tree,
        ),
        fuzz.Target("retarget_config", RetargetConfig.from_yaml, _retarget_seeds, fuzz.finite_tree),
        fuzz.Target("tracker_replay", ReplayTracker, ft.recording_samples, ft.check_replay),
    ]
    return {t.name: t for t in out}


def run(full: bool = True, seed: int = 0, only: list[str] | None = None) -> dict:
    """Fuzz every loader (``only``: some of them): the per-loader counts and the totals."""
    n = FULL if full else QUICK
    torch.set_num_threads(1)  # tiny networks and arrays: one thread is fastest and leaves the other core
    t0 = time.perf_counter()
    loaders = {}
    for name, target in targets().items():
        if only and name not in only:
            continue
        stats = fuzz.run_target(target, n, seed, keep=5)
        loaders[name] = {k: stats[k] for k in COUNTS} | {
            "peak_alloc_bytes": stats["peak_alloc_bytes"],
            "seconds": stats["seconds"],
            "worst_alloc_input": stats["worst_alloc_input"],
            "slowest_input": stats["slowest_input"],
            "failed": [{k: f[k] for k in ("how", "problem", "error", "message")} for f in stats["failed"]],
        }
        print(f"{name}: {json.dumps({k: stats[k] for k in COUNTS})}", file=sys.stderr, flush=True)
    return {
        "bench": "reliability_loaders",
        "full": full,
        "seed": seed,
        "inputs_per_loader": n,
        "machine": platform.machine(),
        "loaders": loaders,
        "inputs": sum(v["inputs"] for v in loaders.values()),
        "failures": sum(v["failures"] for v in loaders.values()),
        "seconds": round(time.perf_counter() - t0, 1),
    }


if __name__ == "__main__":
    import faulthandler

    faulthandler.enable()  # a crash in native code (a loader's C extension) leaves a trace
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"{QUICK} inputs per loader instead of {FULL}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", help="loader names (default: all)")
    a = ap.parse_args()
    print(json.dumps(with_versions(run(full=not a.quick, seed=a.seed, only=a.only)), indent=1))
