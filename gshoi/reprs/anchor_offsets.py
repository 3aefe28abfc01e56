"""The anchor-offset baseline (the paper's "2DGS + GeneOH"): joints relative to anchor centres.

Per (frame f, joint k, anchor i), with anchor centre a_i and unit normal n_i::

    x = [ (J_f^k − a_i) / L ,  ((J_f^k − a_i) · n_i) / L ]      C = 4

— GeneOH's offset and signed distance along the anchor normal (its temporal "energies"
are left out, as in every released GeneOH script). L = :data:`LENGTH_SCALE` is a fixed
constant so training and inference match. Decoding: J = mean over anchors of
(a_i + L·x[..., :3]); the normal channel is redundant and ignored by the decoder.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from gshoi.reprs.anchor_selection import T_C, select_anchors
from gshoi.reprs.base import ReprContext, check_features, check_joints, gaussians_like

__all__ = ["LENGTH_SCALE", "AnchorRepresentation"]

#: Fixed length unit of the features (m); see docs/j2gs.md for how it was chosen.
LENGTH_SCALE = 0.05


class AnchorRepresentation:
    """Offsets from anchor Gaussian centres plus the signed distance along their normals."""

    name = "anchor"
    channels = 4

    def __init__(self, n_anchors: int = 25, t_c: float = T_C, scale: float = LENGTH_SCALE) -> None:
        if int(n_anchors) < 1 or not t_c > 0 or not scale > 0:
            raise ValueError(f"anchor representation: need n_anchors ≥ 1, t_c > 0, scale > 0; got "
                             f"{n_anchors}, {t_c}, {scale}")  # fmt: skip
        self.num_anchors, self.t_c, self.scale = int(n_anchors), float(t_c), float(scale)

    @property
    def config(self) -> dict[str, Any]:
        return {"name": self.name, "n_anchors": self.num_anchors, "t_c": self.t_c, "scale": self.scale}

    def __repr__(self) -> str:
        return f"AnchorRepresentation({self.config})"

    def context(
        self,
        joints: Tensor,  # [F, 21, 3]
        gaussians,
        *,
        generator: torch.Generator | None = None,
        anchor_idx: Tensor | None = None,
    ) -> ReprContext:
        """Anchors from ``joints`` (Eq. 5) or the given ``anchor_idx`` [A]."""
        J = check_joints(joints)
        g = gaussians_like(gaussians, J)
        near_count = -1
        if anchor_idx is None:
            sel = select_anchors(J, g.means, self.num_anchors, t_c=self.t_c, generator=generator)
            anchor_idx, near_count = sel.index, sel.near_count
        idx = torch.as_tensor(anchor_idx, dtype=torch.long, device=J.device)
        return ReprContext(J, idx, g.means[idx], g.normals[idx], near_count=near_count)

    def encode(self, joints: Tensor, ctx: ReprContext) -> Tensor:
        """joints [F, 21, 3] → x [F, 21, A, 4]."""
        J = check_joints(joints)
        off = J[:, :, None, :] - ctx.anchors[None, None].to(J)  # [F, 21, A, 3]
        sd = (off * ctx.normals[None, None].to(J)).sum(-1, keepdim=True)
        x = torch.cat([off, sd], dim=-1) / self.scale
        check_features(x, ctx, self.channels)
        return x

    def decode(self, x: Tensor, ctx: ReprContext) -> Tensor:
        """x [F, 21, A, 4] → joints [F, 21, 3] = mean over anchors of (a_i + offset)."""
        check_features(x, ctx, self.channels)
        return (ctx.anchors[None, None].to(x) + self.scale * x[..., :3]).mean(dim=2)
