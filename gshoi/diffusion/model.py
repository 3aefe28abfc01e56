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

**Conditional** networks (``ModelConfig.conditional``, issue 15) diffuse in *joint space*: the
diffused variable is the correction Δ [B, F, 21, 3] that takes the noisy input joints to the
clean ones (normalised by one length ``res_std``), and the noisy input's representation
``cond`` [B, F, 21, A, C] is the condition. The anchors of ``cond`` are embedded and pooled into
the (frame, joint) tokens as above, the token also gets a linear embedding of x_t, and a linear
head reads x0 (the clean Δ) from each token. Why joint space: a misplaced joint moves every
anchor's feature the same way, so its error lives in the 3 numbers of Δ, not in A·C independent
features; the decode is then J_noisy + Δ, exact, with no anchor average to leak input noise.
The head starts at zero, so an untrained network returns the input unchanged (Δ = 0). The
condition's embedding does not depend on t or x_t: :meth:`DenoiserNet.embed_condition` is run
once per window and reused by every sampler step. ``causal`` masks attention so that frame f
sees frames ≤ f only (the live model, item 4).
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
    """ε-predictor: ``net(x [B, F, 21, A, C], t [B] long) -> eps [B, F, 21, A, C]``; conditional:
    ``net(x_t [B, F, 21, 3], t [B], cond [B, F, 21, A, C]) -> x0 [B, F, 21, 3]`` (normalised Δ).

    Buffers ``x_mean`` / ``x_std`` [C] hold per-channel statistics of the training data;
    :meth:`normalize` maps representations into the unit-scale space the diffusion runs in
    (identity until :meth:`set_normalization` is called).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d, h, c = cfg.width, cfg.anchor_width, cfg.channels
        self.conditional, self.causal = bool(cfg.conditional), bool(cfg.causal)
        self.anchor_mlp = nn.Sequential(nn.Linear(c, h), nn.GELU(), nn.Linear(h, h), nn.GELU())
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
        self.register_buffer("x_mean", torch.zeros(c))
        self.register_buffer("x_std", torch.ones(c))
        if self.conditional:
            self.res_in = nn.Linear(3, d)
            self.res_out = nn.Linear(d, 3)
            nn.init.zeros_(self.res_out.weight)
            nn.init.zeros_(self.res_out.bias)
            self.register_buffer("res_std", torch.ones(1))
            return
        # head on [token, anchor embedding]: the linear map is split so the token part is computed
        # once per token and broadcast over its anchors
        self.head_tok = nn.Linear(d, h)
        self.head_anc = nn.Linear(h, h, bias=False)
        self.head_out = nn.Sequential(nn.GELU(), nn.Linear(h, c))
        nn.init.zeros_(self.head_out[1].weight)
        nn.init.zeros_(self.head_out[1].bias)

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

    @torch.no_grad()
    def set_residual_scale(self, std: float) -> None:
        """The length (m) that divides the joint corrections Δ of a conditional network."""
        self.res_std.fill_(max(float(std), 1e-6))

    def normalize_residual(self, r: Tensor) -> Tensor:
        """Δ [..., 3] in metres → unit scale (conditional networks)."""
        return r / self.res_std.to(r.dtype)

    def denormalize_residual(self, z: Tensor) -> Tensor:
        """Unit-scale Δ [..., 3] → metres."""
        return z * self.res_std.to(z.dtype)

    # --- forward --------------------------------------------------------------------------
    def _check(self, shape: tuple[int, ...], what: str) -> None:
        cfg = self.cfg
        if len(shape) != 5 or shape[2] != cfg.joints or shape[4] != cfg.channels or shape[1] > cfg.frames:
            raise ShapeError(
                f"DenoiserNet expects {what} [B, F<={cfg.frames}, {cfg.joints}, A, {cfg.channels}]: {shape}"
            )

    def _tokens(self, x: Tensor) -> Tensor:
        """Anchor features x [B, F, J, A, C] → (frame, joint) tokens [B, F, J, d] with embeddings."""
        e = self.anchor_mlp(x)  # [B, F, J, A, h]
        pooled = torch.cat([e.mean(dim=3), e.amax(dim=3)], dim=-1)  # [B, F, J, 2h]
        tok = self.pool_proj(pooled)  # [B, F, J, d]
        return tok + self.joint_emb[None, None] + self.frame_emb[None, : x.shape[1], None]

    def _encode(self, tok: Tensor, t: Tensor) -> Tensor:
        """Tokens [B, F, J, d] + step embedding → transformer outputs [B, F, J, d]."""
        B, F, J, d = tok.shape
        if t.shape != (B,):
            raise ShapeError(f"DenoiserNet expects t [{B}] (one step per sample), got {tuple(t.shape)}")
        tok = tok + self.time_mlp(timestep_embedding(t, d).to(tok.dtype))[:, None, None]
        mask = None
        if self.causal:  # token (f, j) attends to every joint of frames <= f
            frame = torch.arange(F, device=tok.device).repeat_interleave(J)
            mask = frame[None, :] > frame[:, None]  # True = not allowed
        return self.out_norm(self.encoder(tok.reshape(B, F * J, d), mask=mask)).reshape(B, F, J, d)

    def embed_condition(self, cond: Tensor) -> Tensor:
        """A conditional network's condition cond [B, F, 21, A, C] (normalised) → tokens [B, F, 21, d];
        independent of t and x_t, so samplers compute it once per window."""
        self._check(tuple(cond.shape), "cond")
        return self._tokens(cond)

    def forward(
        self, x: Tensor, t: Tensor, cond: Tensor | None = None, *, cond_tokens: Tensor | None = None
    ) -> Tensor:
        if not self.conditional:
            if cond is not None or cond_tokens is not None:
                raise ShapeError("this DenoiserNet is unconditional; it takes no cond")
            self._check(tuple(x.shape), "x")
            e = self.anchor_mlp(x)
            y = self._encode(self._tokens(x), t)
            hid = self.head_tok(y)[:, :, :, None] + self.head_anc(e)  # [B, F, J, A, h]
            return self.head_out(hid)
        if cond_tokens is None:
            if cond is None:
                raise ShapeError("a conditional DenoiserNet needs cond [B, F, 21, A, C] (or cond_tokens)")
            cond_tokens = self.embed_condition(cond)
        if x.shape != (*cond_tokens.shape[:3], 3):
            raise ShapeError(
                f"a conditional DenoiserNet diffuses joint corrections [B, F, 21, 3] = "
                f"{[*cond_tokens.shape[:3], 3]}, got x {tuple(x.shape)}"
            )
        return self.res_out(self._encode(cond_tokens + self.res_in(x), t))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
