"""Anchor selection (paper Eq. 5): object Gaussians near the hand's joint trajectory.

Anchors are drawn from the object Gaussians whose centres lie within ``t_c`` (10 mm) of
the union of the window's joint trajectory (all frames, all 21 joints). ``n_a`` of them
are drawn uniformly at random without replacement from the given ``torch.Generator``.

Fallback (documented in docs/j2gs.md): when fewer than ``n_a`` Gaussians are within
``t_c`` — a hand hovering away from the object, or a sparse fit — every near Gaussian
is kept and the rest are filled up with the next-nearest Gaussians by trajectory
distance (deterministic, nearest first). Only if the object has fewer than ``n_a``
Gaussians in total are some drawn again (with replacement).

Distances use a KD-tree (scipy ``cKDTree``) over the F·21 trajectory points, queried
with every Gaussian centre: O(N log(F·21)), about a millisecond for 20k Gaussians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gshoi.errors import GshoiError

__all__ = ["AnchorSelection", "select_anchors", "trajectory_distance"]

T_C = 0.01  # metres (Eq. 5)


@dataclass
class AnchorSelection:
    index: Tensor  # [A] long, into the Gaussians (CPU)
    near_count: int  # Gaussians within t_c of the trajectory
    fallback: bool  # True when fewer than A were near


def trajectory_distance(joints: Tensor, means: Tensor) -> np.ndarray:
    """Distance (m) of every Gaussian centre means [N, 3] to the joint trajectory [F, 21, 3] → [N]."""
    from scipy.spatial import cKDTree

    traj = joints.detach().reshape(-1, 3).to("cpu", torch.float64).numpy()
    pts = means.detach().to("cpu", torch.float64).numpy()
    d, _ = cKDTree(traj).query(pts, k=1)
    return np.asarray(d, dtype=np.float64)


def select_anchors(
    joints: Tensor,  # [F, 21, 3]
    means: Tensor,  # [N, 3]
    n_a: int,
    *,
    t_c: float = T_C,
    generator: torch.Generator | None = None,
) -> AnchorSelection:
    """Eq. 5 with the nearest-first fallback (module docstring). Seeded by ``generator``."""
    if n_a < 1:
        raise GshoiError(f"n_a (number of anchors) must be ≥ 1, got {n_a}")
    N = int(means.shape[0])
    if N == 0:
        raise GshoiError("select_anchors: the object has no Gaussians")
    if generator is None:
        generator = torch.Generator().manual_seed(0)
    d = trajectory_distance(joints, means)
    near = np.flatnonzero(d <= t_c)
    if len(near) >= n_a:
        pick = torch.randperm(len(near), generator=generator, device=generator.device)[:n_a].cpu()
        return AnchorSelection(torch.as_tensor(near, dtype=torch.long)[pick], len(near), False)
    order = np.argsort(d, kind="stable")  # nearest first; includes every near one
    chosen = torch.as_tensor(order[: min(n_a, N)], dtype=torch.long)
    if N < n_a:
        extra = torch.randint(0, N, (n_a - N,), generator=generator, device=generator.device).cpu()
        chosen = torch.cat([chosen, chosen[extra]])
    return AnchorSelection(chosen, len(near), True)
