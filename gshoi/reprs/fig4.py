"""Reproduce the paper's Fig. 4: Euclidean vs J2GS distance of query points to an anchor.

Query points walk along a surface normal of the object's ground-truth mesh from inside to
outside. Their Euclidean distance to an anchor Gaussian is continuous across the surface;
their J2GS distance (from depth splatted into a joint camera at the query point looking at
the anchor) is smooth outside, where the splatted depth lands on the surface, and jumps
inside, where the camera sees the coarse interior Gaussians that outside-in training
leaves behind. Used by ``tests/core/reprs/test_fig4.py`` and ``bench/fig4.py`` (the plot).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

from gshoi.mesh import MeshSDF
from gshoi.reprs.j2gs import j2gs_distance

#: The paper's joint cameras for this figure: 32 × 32 px with a narrow 4° view.
FIG4_SIZE, FIG4_FOV_DEG = 32, 4.0


@dataclass
class Fig4Curve:
    sdf_mm: np.ndarray  # [Q] signed distance of the query points to the GT mesh (mm, + outside)
    euclidean_mm: np.ndarray  # [Q]
    j2gs_mm: np.ndarray  # [Q]


def fig4_curve(
    mesh: trimesh.Trimesh,
    gaussians,
    *,
    vertex: int,
    anchor_range_mm: tuple[float, float] = (15.0, 25.0),
    extent_mm: float = 6.0,
    step_mm: float = 0.25,
    seed: int = 0,
    size: int = FIG4_SIZE,
    fov_deg: float = FIG4_FOV_DEG,
) -> Fig4Curve:
    """Distances along the normal of mesh vertex ``vertex`` to a random nearby anchor."""

    rng = np.random.default_rng(seed)
    p = mesh.vertices[vertex]
    n = mesh.vertex_normals[vertex]
    means = gaussians.means.detach().cpu().numpy()
    d = np.linalg.norm(means - p, axis=1)
    lo, hi = (x * 1e-3 for x in anchor_range_mm)
    cand = np.flatnonzero((d > lo) & (d < hi))
    if len(cand) == 0:
        raise ValueError(f"no Gaussian between {anchor_range_mm} mm of vertex {vertex}")
    a = means[rng.choice(cand)]
    s = np.arange(-extent_mm, extent_mm + 1e-9, step_mm) * 1e-3
    q = p[None] + s[:, None] * n[None]
    qt = torch.as_tensor(q, dtype=torch.float32)
    at = torch.as_tensor(np.repeat(a[None], len(s), 0), dtype=torch.float32)
    D = j2gs_distance(qt, at, gaussians, size=size, fov_deg=fov_deg).numpy()
    sdf = MeshSDF.of(mesh).distance(q)
    return Fig4Curve(
        sdf_mm=np.asarray(sdf) * 1e3, euclidean_mm=np.linalg.norm(q - a, axis=1) * 1e3, j2gs_mm=D * 1e3
    )
