"""Hardware-layer benchmark: merges the servo, tracker and retargeting benchmarks into one JSON.

    python bench/hardware.py

Each part also runs alone (`python bench/hardware_servo.py`, ...). Device peers are the
project's emulators on this machine (pseudo-terminals, loopback WebSockets).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from gshoi.versions import with_versions

sys.path.insert(0, str(Path(__file__).resolve().parent))

PARTS = ("hardware_servo", "hardware_trackers", "hardware_retarget")


def main() -> None:
    import importlib

    out: dict = {"bench": "hardware"}
    for name in PARTS:
        t = time.perf_counter()
        part = importlib.import_module(name).run()
        out[name.removeprefix("hardware_")] = part
        out[f"{name.removeprefix('hardware_')}_bench_s"] = round(time.perf_counter() - t, 2)
    print(json.dumps(with_versions(out), indent=1))


if __name__ == "__main__":
    main()
