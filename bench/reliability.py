"""Reliability benchmark: fuzzed loaders, device fault injection and crash-resume runs, one JSON.

    python bench/reliability.py            # the full runs (≥ 1,000 inputs per loader, ≥ 10,000
                                           # malformed device messages and servo targets, ≥ 50
                                           # signal runs, ≥ 20 kill -9 runs)
    python bench/reliability.py --quick    # the seeded subset CI runs as tests

Each part also runs alone (`python bench/reliability_loaders.py`, `reliability_devices.py`,
`reliability_crash.py`, `reliability_teleop.py`). ``totals`` sums what must be zero: loader
failures, device crashes, unsafe servo commands, torque left on, crash runs that did not resume
identically, and killed teleop recordings that did not read or lost more than 0.1 s.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from gshoi.versions import with_versions

sys.path.insert(0, str(Path(__file__).resolve().parent))

PARTS = ("reliability_loaders", "reliability_devices", "reliability_crash", "reliability_teleop")

#: (part, key) pairs that must be zero, summed over nested dicts.
MUST_BE_ZERO = ("failures", "crashes", "unsafe_commands", "step_cap_violations", "torque_left_on")


def _sum_key(tree, key: str) -> int:
    if isinstance(tree, dict):
        own = tree.get(key)
        if isinstance(own, int | float):  # a part's own total: do not add its items again
            return int(own)
        if isinstance(own, list):  # a list of the failed runs
            return len(own)
        return sum(_sum_key(v, key) for v in tree.values())
    if isinstance(tree, list):
        return sum(_sum_key(v, key) for v in tree)
    return 0


def main(argv: list[str] | None = None) -> int:
    import importlib

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the seeded CI subset instead of the full runs")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out: dict = {"bench": "reliability", "full": not args.quick, "seed": args.seed}
    for name in PARTS:
        t = time.perf_counter()
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            out[name.removeprefix("reliability_")] = {"missing": f"bench/{name}.py is not in this checkout"}
            continue
        out[name.removeprefix("reliability_")] = module.run(full=not args.quick, seed=args.seed)
        out[f"{name.removeprefix('reliability_')}_bench_s"] = round(time.perf_counter() - t, 1)
    out["totals"] = {
        key: _sum_key({k: v for k, v in out.items() if k != "totals"}, key) for key in MUST_BE_ZERO
    }
    print(json.dumps(with_versions(out), indent=1))
    return 0 if not any(out["totals"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
