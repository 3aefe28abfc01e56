"""Posing hand-Gaussian centres for the steps after GDP (the push and contact closing).

The same linear blend skinning the evaluation uses (:func:`gshoi.eval.metrics.hand_points`), in
float64 and for any subset of the hand's Gaussians, so that a step can pose only the skin it
tests, many candidate poses at once.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["joint_transforms", "skin_points"]


def joint_transforms(hand, pose: Tensor, trans: Tensor, shape: Tensor) -> Tensor:
    """The hand's joint transforms [B, 16, 4, 4] (float64) for poses [B, 16, 3], trans [B, 3]
    and one shape [S]."""
    with torch.no_grad():
        return hand.forward(pose, trans, shape.expand(pose.shape[0], -1)).transforms.double()


def skin_points(T: Tensor, canon: Tensor, weights: Tensor) -> Tensor:
    """Posed centres [B, n, 3] of hand Gaussians with canonical centres [n, 3] and skinning weights
    [n, 16] under joint transforms T [B, 16, 4, 4] (linear blend skinning, as the evaluation)."""
    A = torch.einsum("nj,bjmk->bnmk", weights, T)  # [B, n, 4, 4]
    return torch.einsum("bnij,nj->bni", A[..., :3, :3], canon) + A[..., :3, 3]
