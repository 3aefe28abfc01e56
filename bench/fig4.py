"""Plot the paper's Fig. 4 on gshoi's Gaussians and print one JSON object of its statistics.

    python bench/fig4.py [--ply OBJ.ply --mesh OBJECT] [--out docs/img/fig4_j2gs.png]

Without --ply it uses synthetic as-if-trained Gaussians on a 40 mm sphere; with --ply it
uses Gaussians fitted by ``gshoi object fit`` and their ground-truth object (an object spec,
docs/objects.md).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import trimesh

from gshoi.reprs.fig4 import fig4_curve
from gshoi.versions import with_versions


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ply", help="object Gaussians (PLY) fitted to --mesh")
    ap.add_argument("--mesh", default=None, help="ground-truth object: shape:NAME, FAMILY-NNNN or mesh file")
    ap.add_argument("--out", default="docs/img/fig4_j2gs.png")
    ap.add_argument("--curves", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.ply:
        from gshoi.data.object_spec import load_object_mesh
        from gshoi.gaussians import read_ply

        mesh, gaussians, source = load_object_mesh(args.mesh), read_ply(args.ply), args.ply
    else:
        from gshoi.gaussians.synthetic import synthetic_object_gaussians

        mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
        gaussians, source = synthetic_object_gaussians(mesh, seed=args.seed), "synthetic sphere"
    rng = np.random.default_rng(args.seed)
    curves = [
        fig4_curve(mesh, gaussians, vertex=int(v), seed=k, extent_mm=10.0)
        for k, v in enumerate(rng.choice(len(mesh.vertices), size=args.curves, replace=False))
    ]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for c in curves:
        axes[0].plot(c.sdf_mm, c.euclidean_mm, lw=1.5)
        axes[1].plot(c.sdf_mm, c.j2gs_mm, lw=1.5)
    for ax, title in zip(axes, ("Euclidean distance to anchor", "J2GS distance to anchor"), strict=True):
        ax.axvline(0.0, color="k", lw=0.8, ls="--")
        ax.set_xlabel("query point SDF to GT mesh (mm, < 0 inside)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("distance (mm)")
    fig.suptitle(f"Fig. 4 reproduction ({source}): one line per query ray")
    fig.tight_layout()
    import pathlib

    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)

    def max_step(c, mask):
        return float(np.abs(np.diff(c.j2gs_mm[mask])).max())

    print(json.dumps(with_versions({
        "bench": "fig4",
        "source": source,
        "png": args.out,
        "euclidean_max_step_mm": max(float(np.abs(np.diff(c.euclidean_mm)).max()) for c in curves),
        "j2gs_max_step_outside_mm": max(max_step(c, c.sdf_mm > 0.5) for c in curves),
        "j2gs_max_step_inside_mm": max(max_step(c, c.sdf_mm < -0.5) for c in curves),
        "step_mm": 0.25,
    }), indent=1))  # fmt: skip


if __name__ == "__main__":
    main()
