"""The denoiser network: a small pre-norm transformer over (frame, joint) tokens.

Input x [B, F, 21, A, C]: for every frame f and joint k, a set of A anchors each carrying C
features (J2GS offsets/distances or anchor-Gaussian offsets). Tokens are the F × 21
(frame, joint) pairs — 210 for 10-frame windows — because

* anchors are an unordered, variable set: they are embedded by one shared MLP and pooled
  (mean + max) into their (frame, joint) token, so the network is anchor-permutation
  equivariant and runs with any A;
* joints and frames are few and ordered: attention over all 210 tokens mixes space (which
  joint) and time (which frame) in one stage, instead of GeneOH's separate spatial/temporal
  stages, at a cost that 2 CPU cores carry (see docs/diffusion.md for the measured sizes);
* the output for each anchor is read from [token output, that anchor's embedding] by a
  shared head, so eps keeps the anchor layout and permutes with the anchors.

Learned joint and frame embeddings plus a sinusoidal timestep embedding (through an MLP) are
added to every token.

A ``conditional`` network (issue 15) takes the noisy input's normalised features as a second
input ``cond`` beside x_t, concatenated per anchor, and returns the clean features x0 as
``cond + correction`` (the correction head starts at zero, so an untrained network returns
its input unchanged): ``net(x_t, t, cond) -> x0``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from gshoi.diffusion.config import ModelConfig
from gshoi.errors import ShapeError

__all__ = ["DenoiserNet", "ModelConfig", "timestep_embedding"]


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal embedding of integer steps t [B] → [B, dim] (float32)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)
    if dim % 2:
        emb = torch.cat([emb, torch.zeros_like(emb[:, :1])], dim=-1)
    return emb


class DenoiserNet(nn.Module):
    """ε-predictor: ``net(x [B, F, 21, A, C], t [B] long) -> eps [B, F, 21, A, C]``; with
    ``cfg.conditional``, an x0-predictor: ``net(x_t, t, cond [B, F, 21, A, C]) -> x0``.

    Buffers ``x_mean`` / ``x_std`` [C] hold per-channel statistics of the training data;
    :meth:`normalize` maps representations into the unit-scale space the diffusion runs in
    (identity until :meth:`set_normalization` is called).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, h, c = cfg.width, cfg.anchor_width, cfg.channels
        self.conditional = bool(cfg.conditional)
        c_in = 2 * c if self.conditional else c
        self.anchor_mlp = nn.Sequential(nn.Linear(c_in, h), nn.GELU(), nn.Linear(h, h), nn.GELU())
        self.pool_proj = nn.Linear(2 * h, d)
        self.joint_emb = nn.Parameter(torch.zeros(cfg.joints, d))
        self.frame_emb = nn.Parameter(torch.zeros(cfg.frames, d))
        nn.init.normal_(self.joint_emb, std=0.02)
        nn.init.normal_(self.frame_emb, std=0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.GELU(), nn.Linear(d, d))
        layer = nn.TransformerEncoderLayer(
            d, cfg.heads, cfg.ff, cfg.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.out_norm = nn.LayerNorm(d)
        # head on [token, anchor embedding]: the linear map is split so the token part is computed
        # once per token and broadcast over its anchors
        self.head_tok = nn.Linear(d, h)
        self.head_anc = nn.Linear(h, h, bias=False)
        self.head_out = nn.Sequential(nn.GELU(), nn.Linear(h, c))
        nn.init.zeros_(self.head_out[1].weight)
        nn.init.zeros_(self.head_out[1].bias)
        self.register_buffer("x_mean", torch.zeros(c))
        self.register_buffer("x_std", torch.ones(c))

    # --- normalisation --------------------------------------------------------------------
    @torch.no_grad()
    def set_normalization(self, mean: Tensor, std: Tensor) -> None:
        """Per-channel statistics mean, std [C] of the training representations."""
        self.x_mean.copy_(mean.to(self.x_mean))
        self.x_std.copy_(std.to(self.x_std).clamp_min(1e-6))

    def normalize(self, x: Tensor) -> Tensor:
        """Representation x [..., C] → unit-scale z [..., C]."""
        return (x - self.x_mean.to(x.dtype)) / self.x_std.to(x.dtype)

    def denormalize(self, z: Tensor) -> Tensor:
        """z [..., C] → representation x [..., C]."""
        return z * self.x_std.to(z.dtype) + self.x_mean.to(z.dtype)

    # --- forward --------------------------------------------------------------------------
    def forward(self, x: Tensor, t: Tensor, cond: Tensor | None = None) -> Tensor:
        cfg = self.cfg
        if x.dim() != 5 or x.shape[2] != cfg.joints or x.shape[4] != cfg.channels or x.shape[1] > cfg.frames:
            raise ShapeError(
                f"DenoiserNet expects x [B, F<={cfg.frames}, {cfg.joints}, A, {cfg.channels}], "
                f"got {tuple(x.shape)}"
            )
        B, F, J = x.shape[:3]
        if t.shape != (B,):
            raise ShapeError(f"DenoiserNet expects t [{B}] (one step per sample), got {tuple(t.shape)}")
        if self.conditional:
            if cond is None or cond.shape != x.shape:
                got = None if cond is None else tuple(cond.shape)
                raise ShapeError(
                    f"a conditional DenoiserNet needs cond shaped like x {tuple(x.shape)}, got {got}"
                )
            e = self.anchor_mlp(torch.cat([x, cond], dim=-1))  # [B, F, J, A, h]
        elif cond is not None:
            raise ShapeError("this DenoiserNet is unconditional; it takes no cond")
        else:
            e = self.anchor_mlp(x)  # [B, F, J, A, h]
        pooled = torch.cat([e.mean(dim=3), e.amax(dim=3)], dim=-1)  # [B, F, J, 2h]
        tok = self.pool_proj(pooled)  # [B, F, J, d]
        tok = tok + self.joint_emb[None, None] + self.frame_emb[None, :F, None]
        temb = self.time_mlp(timestep_embedding(t, cfg.width).to(tok.dtype))  # [B, d]
        tok = tok + temb[:, None, None]
        y = self.out_norm(self.encoder(tok.reshape(B, F * J, cfg.width))).reshape(B, F, J, cfg.width)
        hid = self.head_tok(y)[:, :, :, None] + self.head_anc(e)  # [B, F, J, A, h]
        out = self.head_out(hid)
        return cond + out if self.conditional else out

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
