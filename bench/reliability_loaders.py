"""Fuzzed loaders: per-loader counts of mutated and generated inputs (gshoi.testing.fuzz).

    python bench/reliability_loaders.py            # ≥ 1,000 inputs per loader
    python bench/reliability_loaders.py --quick    # the size of the CI subset

Every input must end in valid finite data (``ok``) or a GshoiError naming the file and field
(``refused``); anything else is a ``failure``, listed with the input that caused it. The MANO
targets use the synthetic MANO-format model of ``tests/synthetic_mano.py`` (real MANO files are
licensed and never available here).
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import tempfile
from pathlib import Path

from gshoi.testing import fuzz
from gshoi.testing import fuzz_targets as T
from gshoi.versions import with_versions

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def _targets(workdir: Path) -> dict:
    from synthetic_mano import make_model, mirror_model

    from gshoi.hand.mano import ManoHand

    mano = workdir / "MANO_RIGHT.pkl"
    mano.write_bytes(pickle.dumps(make_model(seed=3), protocol=2))
    return {
        "ply": T.ply_target,
        "pose_track": T.pose_track_target,
        "recording": T.recording_target,
        "dataset": T.dataset_target,
        "dataset_preset": T.preset_target,
        "checkpoint": lambda: T.checkpoint_target(shipped=False),
        "mano_model": lambda: T.mano_target([make_model(seed=1), mirror_model(make_model(seed=2))]),
        "mano_sequence": lambda: T.mano_sequence_target(ManoHand(mano)),
    }


def run(full: bool = True, seed: int = 0) -> dict:
    n = 1000 if full else 60
    out: dict = {"inputs_per_loader": n, "loaders": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, make in _targets(Path(tmp)).items():
            stats = fuzz.run_target(make(), n, seed=seed)
            stats["failed"] = stats["failed"][:5]
            out["loaders"][name] = stats
    out["failures"] = sum(s["failures"] for s in out["loaders"].values())
    for s in out["loaders"].values():
        s["failures_count"] = s.pop("failures")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(json.dumps(with_versions(run(full=not a.quick, seed=a.seed)), indent=1, default=str))


if __name__ == "__main__":
    main()
