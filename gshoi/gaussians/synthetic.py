"""Synthetic "as-if-trained" object Gaussians, for tests and figures that must not wait for a fit.

Real 2DGS output trained from outside-in cameras is coarse: surface surfels sit around and
mostly *inside* the true surface, and interior surfels that no training view ever saw
stay scattered inside (paper Fig. 3). This builder mimics that distribution explicitly:
surfels sampled on the mesh surface, pushed inwards by a random depth, plus random
interior surfels. Use :func:`gshoi.gaussians.object_fit.fit_object_gaussians` for real fits.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from gshoi.gaussians.core import Gaussians


def synthetic_object_gaussians(
    mesh: trimesh.Trimesh,
    *,
    n_surface: int = 4000,
    n_interior: int = 1000,
    inward_mm: tuple[float, float] = (1.0, 0.8),
    seed: int = 0,
) -> Gaussians:
    """Surface surfels offset inwards by N(mean, std) mm plus interior surfels.

    mesh: a watertight mesh (metres). Surface surfels are tangent to the surface with a
    size from the sampling density; interior ones have random orientations.
    """
    rng = np.random.default_rng(seed)
    pts, fid = trimesh.sample.sample_surface(mesh, n_surface, seed=int(rng.integers(2**31)))
    normals = mesh.face_normals[fid]
    depth = rng.normal(inward_mm[0], inward_mm[1], size=(n_surface, 1)) * 1e-3
    surf = pts - np.clip(depth, -1e-3, None) * normals
    spacing = float(np.sqrt(mesh.area / n_surface))
    s_scales = spacing * rng.uniform(0.6, 1.0, size=(n_surface, 2))
    lo, hi = mesh.bounds
    inner = []
    while sum(len(x) for x in inner) < n_interior:
        cand = rng.uniform(lo, hi, size=(4 * n_interior, 3))
        from gshoi.mesh import winding_number

        inner.append(cand[winding_number(mesh.vertices, mesh.faces, cand) > 0.5])
    inner = np.concatenate(inner)[:n_interior] if inner else np.zeros((0, 3))
    i_normals = rng.normal(size=(n_interior, 3))
    means = np.concatenate([surf, inner])
    nrm = np.concatenate([normals, i_normals])
    scales = np.concatenate([s_scales, 1.2 * spacing * rng.uniform(0.5, 1.0, size=(n_interior, 2))])
    opac = np.concatenate([rng.uniform(0.6, 0.95, n_surface), rng.uniform(0.2, 0.7, n_interior)])
    colors = np.clip(0.6 + 0.1 * rng.normal(size=(len(means), 3)), 0, 1)
    f = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    return Gaussians.from_points(f(means), f(nrm), scales=f(scales), colors=f(colors), opacities=f(opac))
