"""Paper Fig. 4: the J2GS distance flags penetration, the Euclidean distance does not."""

from __future__ import annotations

import numpy as np
import trimesh

from gshoi.gaussians.synthetic import synthetic_object_gaussians
from gshoi.reprs.fig4 import fig4_curve


def test_j2gs_distance_jumps_inside_but_euclidean_is_continuous():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    gaussians = synthetic_object_gaussians(mesh, seed=0)
    rng = np.random.default_rng(0)
    jumps_inside = 0
    vertices = rng.choice(len(mesh.vertices), size=4, replace=False)
    for k, v in enumerate(vertices):
        c = fig4_curve(mesh, gaussians, vertex=int(v), seed=k)
        step = np.abs(np.diff(c.sdf_mm)).max()
        assert abs(step - 0.25) < 0.01  # the walk is along the normal, 0.25 mm per step
        # Euclidean distance is 1-Lipschitz along the walk: no jumps anywhere.
        assert np.abs(np.diff(c.euclidean_mm)).max() <= step + 1e-6
        outside = c.sdf_mm > 0.5
        inside = c.sdf_mm < -0.5
        d_out = np.abs(np.diff(c.j2gs_mm[outside]))
        d_in = np.abs(np.diff(c.j2gs_mm[inside]))
        # Outside, splatted depth lands on the surface: D varies smoothly (bounded slope).
        assert d_out.max() < 6 * step, d_out.max()
        # Inside, the camera sees interior Gaussians: D jumps by millimetres between steps.
        jumps_inside += bool(d_in.max() > 12 * step)
        # And outside, far enough, D approaches the Euclidean distance (the anchor is seen).
        far = c.sdf_mm > 4.0
        assert np.all(c.j2gs_mm[far] <= c.euclidean_mm[far] + 1.0)
    assert jumps_inside >= 3
