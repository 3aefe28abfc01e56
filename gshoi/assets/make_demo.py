"""Copy one benchmark test object and one of its sequences into ``gshoi/assets/demo/``.

    python -m gshoi.assets.make_demo --data DATASET_DIR [--sequence SID]

The demo (``gshoi demo``) denoises that sequence's noisy track. By default the first test
sequence of the first held-out family is taken, so the shipped model has never seen the object.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from gshoi.data.dataset import Dataset
from gshoi.io import atomic_path, atomic_write

DEMO_DIR = Path(__file__).parent / "demo"


def make_demo(data: str | Path, sequence: str | None = None, out: Path = DEMO_DIR) -> Path:
    ds = Dataset.open(data)
    if sequence is None:
        held = set(ds.manifest.get("held_out_families", []))
        tests = ds.sequences("test")
        fam = {s: ds.manifest["objects"][ds.object_of(s)].get("family") for s in tests}
        pick = [s for s in tests if fam[s] in held] or tests
        sequence = pick[0]
    oid = ds.object_of(sequence)
    out.mkdir(parents=True, exist_ok=True)
    copies = {
        "gaussians.ply": ds.object_dir(oid) / "gaussians.ply",
        "mesh.obj": ds.object_dir(oid) / "mesh.obj",
    }
    copies.update({f"{name}.npz": ds.track_path(sequence, name) for name in ("gt", "noisy")})
    for dst, src in copies.items():
        with atomic_path(out / dst) as tmp:
            shutil.copyfile(src, tmp)
    info = {
        "object": oid,
        "sequence": sequence,
        "split": ds.manifest["sequences"][sequence].get("split"),
        "family": ds.manifest["objects"][oid].get("family"),
        "dataset_seed": ds.manifest.get("seed"),
        "dataset_preset": ds.manifest.get("preset"),
        "noise": ds.manifest.get("noise"),
    }
    atomic_write(out / "info.json", json.dumps(info, indent=1, default=str))
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--sequence")
    a = p.parse_args()
    print(make_demo(a.data, a.sequence))


if __name__ == "__main__":
    main()
