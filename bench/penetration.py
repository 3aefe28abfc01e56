"""Two-sided penetration benchmark: prints one JSON object.

    python bench/penetration.py [--samples S] [--repeats K] [--push-mm D]

Times :func:`gshoi.data.penetration.two_sided_penetration` for one OpenHand pose (its skin:
7362 vertices, 14720 faces) against the built-in mug with S area-uniform surface samples
(median of K calls; the object's MeshSDF is built once, outside the timing, as a caller
would), and reports both depths for a constructed grasp of the mug's body and for the same
grasp pushed D mm further into the mug (through its thin wall).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

import numpy as np  # noqa: E402

from gshoi.versions import with_versions  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--push-mm", type=float, default=8.0)
    args = ap.parse_args()

    import torch
    import trimesh

    torch.set_num_threads(1)
    from gshoi.data.penetration import two_sided_penetration
    from gshoi.data.shapes import make_shape
    from gshoi.hand import OpenHand
    from gshoi.mesh import MeshSDF
    from sim.constructed_grasp import side_grasp

    hand, mug = OpenHand(), make_shape("mug")
    pose, trans = side_grasp(hand, mug, approach="-x")  # the palm on the body, away from the handle
    samples = np.asarray(trimesh.sample.sample_surface(mug, args.samples, seed=0)[0])
    t = time.perf_counter()
    sdf = MeshSDF.of(mug)
    build_s = time.perf_counter() - t
    out: dict = {"machine": platform.machine(), "torch_threads": 1, "object_samples": args.samples}
    out["object"] = {"name": "mug", "faces": len(mug.faces), "meshsdf_build_s": round(build_s, 4)}
    for name, shift in (("grasp", 0.0), (f"pushed_{args.push_mm:g}mm", 1e-3 * args.push_mm)):
        tr = trans + torch.tensor([shift, 0.0, 0.0])  # +x: into the mug from the palm's side
        with torch.no_grad():
            skin = hand.forward(pose[None], tr[None], None, with_vertices=True).vertices[0].double().numpy()
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            r = two_sided_penetration(skin, hand.faces, sdf, samples)
            times.append(time.perf_counter() - t)
        out[name] = {
            **{k: round(v, 3) if isinstance(v, float) else v for k, v in r.items()},
            "seconds_median": round(float(np.median(times)), 4),
        }
    out["skin"] = {"vertices": len(skin), "faces": len(hand.faces)}
    print(json.dumps(with_versions(out), indent=1))


if __name__ == "__main__":
    main()
