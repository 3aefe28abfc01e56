"""User-mesh solid check timing: a fused-handle teacup of about 20k faces.

    OMP_NUM_THREADS=1 .venv/bin/python bench/user_mesh.py [--sections 128 --minor 48 --major 160]

Prints one JSON object: the mesh's size, the median time (of ``--repeat`` runs, after one
warm-up that compiles the numba kernels, timed separately) of the face-crossing test
(``self_intersections``), the nested-parts test, the whole ``load_user_mesh(repair="none")``,
and of the former offset heuristic (``buried_fraction`` at 0.1 % of the size) for comparison,
with the fraction it measured (it refused above 0.2 %).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from gshoi.versions import with_versions

_CUP = [
    (0, 0),
    (0.035, 0),
    (0.04, 0.002),
    (0.045, 0.07),
    (0.043, 0.072),
    (0.041, 0.07),
    (0.036, 0.008),
    (0, 0.006),
]


def _median(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sections", type=int, default=128, help="cup body: sections of revolution")
    ap.add_argument("--minor", type=int, default=48, help="handle tube: sections around the tube")
    ap.add_argument("--major", type=int, default=200, help="handle tube: sections along the ring")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    import trimesh

    from gshoi.data import user_mesh
    from gshoi.mesh import buried_fraction

    body = trimesh.creation.revolve(np.array(_CUP, float), sections=args.sections)
    ring = trimesh.creation.torus(0.02, 0.003, major_sections=args.major, minor_sections=args.minor)
    ring.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0]))
    ring.apply_translation([0.064, 0, 0.035])
    cup = body.union(ring)
    t0 = time.perf_counter()
    user_mesh.self_intersections(cup.vertices[:3], cup.faces[:1])  # compile (or load the cache)
    first = time.perf_counter() - t0
    V, F = cup.vertices, cup.faces
    stride = max(1, len(V) // 5000)
    frac = buried_fraction(V, F, offset=1e-3 * float(cup.extents.max()), stride=stride)[0]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "teacup.ply"
        cup.export(path)
        user_mesh.load_user_mesh(path, repair="none")
        report = {
            "command": "bench/user_mesh.py",
            "args": vars(args),
            "faces": len(F),
            "genus": round(1 - cup.euler_number / 2),
            "kernel_first_call_s": round(first, 3),
            "self_intersections_s": round(
                _median(lambda: user_mesh.self_intersections(V, F), args.repeat), 4
            ),
            "crossing_pairs": len(user_mesh.self_intersections(V, F)),
            "nested_parts_s": round(_median(lambda: user_mesh._nested_parts(cup), args.repeat), 4),
            "load_user_mesh_s": round(
                _median(lambda: user_mesh.load_user_mesh(path, repair="none"), args.repeat), 4
            ),
            "legacy_offset_heuristic_s": round(
                _median(
                    lambda: buried_fraction(V, F, offset=1e-3 * float(cup.extents.max()), stride=stride),
                    args.repeat,
                ),
                4,
            ),
            "legacy_buried_fraction": round(float(frac), 5),
            "legacy_refused": bool(frac > 2e-3),
        }
    print(json.dumps(with_versions(report)))


if __name__ == "__main__":
    main()
