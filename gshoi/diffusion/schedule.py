"""Gaussian diffusion with a linear beta schedule, epsilon prediction and GeneOH-style denoising.

The chain is indexed t = 0 … T−1 (t = 0 is the first, least noisy step). ``q_sample`` draws
x_t ~ q(x_t | x_0); the reverse samplers start from a tensor at step ``t0`` and return x_0.

Normalisation: a model may carry per-channel statistics (``model.normalize`` / ``model.denormalize``,
see :class:`gshoi.diffusion.model.DenoiserNet`). :meth:`GaussianDiffusion.loss` and
:meth:`GaussianDiffusion.denoise` take and return *representation* tensors and apply them; the
low-level :meth:`q_sample`, :meth:`sample_ddpm` and :meth:`sample_ddim` work on whatever space
they are given (the model's normalised space when called with a trained model).
"""

from __future__ import annotations

import math
from typing import Protocol

import torch
import torch.nn.functional as nnf
from torch import Tensor

from gshoi.errors import GshoiError, ShapeError

__all__ = ["GaussianDiffusion", "randint", "randn_like"]


class EpsModel(Protocol):
    def __call__(self, x: Tensor, t: Tensor) -> Tensor: ...


def randn_like(x: Tensor, generator: torch.Generator | None) -> Tensor:
    """Standard normal noise shaped like x, drawn from ``generator`` on its own device, moved to x's."""
    dev = generator.device if generator is not None else x.device
    return torch.randn(x.shape, generator=generator, device=dev, dtype=x.dtype).to(x.device)


def randint(high: int, n: int, generator: torch.Generator | None, device: torch.device) -> Tensor:
    """n integers in [0, high) from ``generator`` (on its own device), moved to ``device``: [n] long."""
    dev = generator.device if generator is not None else device
    return torch.randint(0, high, (n,), generator=generator, device=dev).to(device)


def _identity(x: Tensor) -> Tensor:
    return x


def _is_conditional(model) -> bool:
    return bool(getattr(_unwrap(model), "conditional", False))


class _EpsOfX0:
    """A conditional x0-predictor seen as the ε-model the samplers call:
    ε = (x_t − sqrt(ᾱ_t) x̂0) / sqrt(1 − ᾱ_t), x̂0 = model(x_t, t, cond). The condition's tokens
    are computed once (:meth:`~gshoi.diffusion.model.DenoiserNet.embed_condition`) when the model can."""

    def __init__(self, diffusion: GaussianDiffusion, model, cond: Tensor) -> None:
        self.diffusion, self.model = diffusion, model
        embed = getattr(_unwrap(model), "embed_condition", None)
        self.kw = {"cond_tokens": embed(cond)} if embed is not None else {"cond": cond}

    def __call__(self, x: Tensor, t: Tensor) -> Tensor:
        a = self.diffusion._gather(self.diffusion.alphas_cumprod, t, x)
        x0 = self.model(x, t, **self.kw)
        return (x - a.sqrt() * x0) / (1.0 - a).sqrt()


class GaussianDiffusion:
    """DDPM forward process, ε-prediction loss, DDPM and DDIM reverse samplers.

    Schedule buffers are float64 on the CPU; values are gathered per call and cast to the
    input's dtype and device, so one object serves CPU and CUDA tensors.
    """

    def __init__(self, T: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02) -> None:
        if T < 2 or not (0 < beta_start <= beta_end < 1):
            raise GshoiError(
                f"diffusion schedule needs T >= 2 and 0 < beta_start <= beta_end < 1, "
                f"got T={T}, beta_start={beta_start}, beta_end={beta_end}"
            )
        self.T = int(T)
        self.beta_start = float(beta_start)
        self.beta_end = float(beta_end)
        self.betas = torch.linspace(beta_start, beta_end, T, dtype=torch.float64)  # [T]
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, 0)  # ᾱ_t: [T]
        prev = torch.cat([torch.ones(1, dtype=torch.float64), self.alphas_cumprod[:-1]])
        self.alphas_cumprod_prev = prev
        # fixed small posterior variance β̃_t = β_t (1 − ᾱ_{t−1}) / (1 − ᾱ_t); β̃_0 = 0
        self.posterior_variance = self.betas * (1.0 - prev) / (1.0 - self.alphas_cumprod)

    # --- config ---------------------------------------------------------------------------
    @property
    def config(self) -> dict:
        return {"T": self.T, "beta_start": self.beta_start, "beta_end": self.beta_end, "schedule": "linear"}

    @classmethod
    def from_config(cls, cfg: dict) -> GaussianDiffusion:
        if cfg.get("schedule", "linear") != "linear":
            raise GshoiError(f"diffusion schedule {cfg.get('schedule')!r} is not supported (only 'linear')")
        return cls(
            int(cfg.get("T", 1000)), float(cfg.get("beta_start", 1e-4)), float(cfg.get("beta_end", 0.02))
        )

    def __repr__(self) -> str:
        return f"GaussianDiffusion(T={self.T}, beta_start={self.beta_start}, beta_end={self.beta_end})"

    # --- helpers --------------------------------------------------------------------------
    def _gather(self, buf: Tensor, t: Tensor, like: Tensor) -> Tensor:
        """buf[t] for t [B] → [B, 1, …, 1] broadcastable to ``like``, in like's dtype/device."""
        v = buf[t.detach().to("cpu").long()].to(device=like.device, dtype=like.dtype)
        return v.reshape(-1, *([1] * (like.dim() - 1)))

    def _check_t0(self, t0: int) -> int:
        t0 = int(t0)
        if not 0 <= t0 < self.T:
            raise GshoiError(f"t0 must be in [0, {self.T - 1}] for a T={self.T} schedule, got {t0}")
        return t0

    def _tvec(self, t: int, x: Tensor) -> Tensor:
        return torch.full((x.shape[0],), int(t), dtype=torch.long, device=x.device)

    # --- forward process and loss ---------------------------------------------------------
    def q_sample(self, x0: Tensor, t: Tensor | int, noise: Tensor) -> Tensor:
        """x_t = sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε.  x0, noise: [B, ...]; t: [B] long or an int."""
        if isinstance(t, int):
            t = self._tvec(self._check_t0(t), x0)
        a = self._gather(self.alphas_cumprod, t, x0)
        return a.sqrt() * x0 + (1.0 - a).sqrt() * noise

    def predict_x0(self, x_t: Tensor, t: Tensor, eps: Tensor) -> Tensor:
        """x0 implied by x_t and ε at step t: (x_t − sqrt(1 − ᾱ_t) ε) / sqrt(ᾱ_t)."""
        a = self._gather(self.alphas_cumprod, t, x_t)
        return (x_t - (1.0 - a).sqrt() * eps) / a.sqrt()

    def loss(
        self,
        model,
        x0: Tensor,
        generator: torch.Generator | None = None,
        *,
        t: Tensor | None = None,
        noise: Tensor | None = None,
        reduce: bool = True,
        cond: Tensor | None = None,
    ) -> Tensor:
        """The training loss, per sample [B] with ``reduce=False``.

        Unconditional model: ε-prediction MSE on representations x0 [B, F, 21, A, C] (normalised
        by the model's statistics). Conditional model: x0 [B, F, 21, 3] are the joint corrections
        Δ (m) and ``cond`` [B, F, 21, A, C] the noisy input's features; the loss is the x0 MSE of
        the normalised Δ, i.e. a joint-space loss. t [B] (uniform in [0, T) by default) and noise
        (standard normal) are drawn from generator.
        """
        net = _unwrap(model)
        conditional = _is_conditional(model)
        if conditional and cond is None:
            raise GshoiError(
                "a conditional model is trained on (noisy features, correction) pairs: pass cond"
            )
        z0 = net.normalize_residual(x0) if conditional else getattr(net, "normalize", _identity)(x0)
        if t is None:
            t = randint(self.T, z0.shape[0], generator, z0.device)
        if noise is None:
            noise = randn_like(z0, generator)
        if conditional:
            pred, target = model(self.q_sample(z0, t, noise), t, net.normalize(cond)), z0
        else:
            pred, target = model(self.q_sample(z0, t, noise), t), noise
        if reduce:
            return nnf.mse_loss(pred, target)
        return ((pred - target) ** 2).flatten(1).mean(1)

    # --- reverse samplers -----------------------------------------------------------------
    @torch.no_grad()
    def sample_ddpm(
        self, model: EpsModel, x_t: Tensor, t0: int, generator: torch.Generator | None = None
    ) -> Tensor:
        """Ancestral sampling from step t0 down to 0 (t0 + 1 model calls), fixed small variance β̃_t.

        x_t: [B, ...] a sample at step t0 → x0 [B, ...]. The last step (t = 0) adds no noise.
        """
        t0 = self._check_t0(t0)
        x = x_t
        for t in range(t0, -1, -1):
            tv = self._tvec(t, x)
            eps = model(x, tv)
            beta = float(self.betas[t])
            ab = float(self.alphas_cumprod[t])
            mean = (x - (beta / math.sqrt(1.0 - ab)) * eps) / math.sqrt(1.0 - beta)
            if t > 0:
                x = mean + math.sqrt(float(self.posterior_variance[t])) * randn_like(x, generator)
            else:
                x = mean
        return x

    def ddim_timesteps(self, t0: int, steps: int) -> list[int]:
        """Strided DDIM steps from t0 to 0, descending, unique; at most t0 + 1 of them."""
        t0 = self._check_t0(t0)
        if steps < 1:
            raise GshoiError(f"DDIM needs steps >= 1, got {steps}")
        steps = min(int(steps), t0 + 1)
        if steps == 1:
            return [t0]
        ts = [round(t0 - i * t0 / (steps - 1)) for i in range(steps)]
        out: list[int] = []
        for t in ts:
            if not out or t < out[-1]:
                out.append(t)
        return out

    @torch.no_grad()
    def sample_ddim(
        self,
        model: EpsModel,
        x_t: Tensor,
        t0: int,
        steps: int,
        generator: torch.Generator | None = None,
        eta: float = 0.0,
    ) -> Tensor:
        """DDIM from step t0 to x0 in ``steps`` model calls (``eta=0``: deterministic).

        x_t: [B, ...] a sample at step t0 → x0 [B, ...]. The final update goes to ᾱ = 1, i.e. x0.
        """
        ts = self.ddim_timesteps(t0, steps)
        x = x_t
        for i, t in enumerate(ts):
            eps = model(x, self._tvec(t, x))
            ab = float(self.alphas_cumprod[t])
            ab_prev = float(self.alphas_cumprod[ts[i + 1]]) if i + 1 < len(ts) else 1.0
            x0 = (x - math.sqrt(1.0 - ab) * eps) / math.sqrt(ab)
            sigma = eta * math.sqrt(max((1.0 - ab_prev) / (1.0 - ab) * (1.0 - ab / ab_prev), 0.0))
            dir_coef = math.sqrt(max(1.0 - ab_prev - sigma**2, 0.0))
            x = math.sqrt(ab_prev) * x0 + dir_coef * eps
            if sigma > 0:
                x = x + sigma * randn_like(x, generator)
        return x

    # --- GeneOH-style denoising -----------------------------------------------------------
    @torch.no_grad()
    def denoise(
        self,
        model,
        x_noisy: Tensor,
        *,
        t0: int = 200,
        sampler: str = "ddim",
        steps: int = 10,
        seeds: int = 1,
        generator: torch.Generator | None = None,
        eta: float = 0.0,
    ) -> Tensor:
        """Clean a noisy representation: q-sample it to step t0, run the reverse chain to 0.

        x_noisy: [B, F, 21, A, C] (or one window [F, 21, A, C]) → same shape. ``sampler`` is
        "ddpm" (t0 + 1 steps) or "ddim" (``steps`` steps). ``seeds > 1`` runs that many
        independent noise draws (folded into the batch) and averages the results.

        A conditional model returns the joint corrections Δ [B, F, 21, 3] (m) instead: the chain
        starts from the noisy input's own correction, 0, q-sampled to t0, with x_noisy as the
        condition at every step (clean joints = noisy joints + Δ).
        """
        if sampler not in ("ddpm", "ddim"):
            raise GshoiError(f"sampler must be 'ddpm' or 'ddim', got {sampler!r}")
        if seeds < 1:
            raise GshoiError(f"seeds must be >= 1, got {seeds}")
        single = x_noisy.dim() == 4
        x = x_noisy.unsqueeze(0) if single else x_noisy
        if x.dim() != 5:
            raise ShapeError(f"x_noisy must be [B, F, 21, A, C] or [F, 21, A, C], got {tuple(x_noisy.shape)}")
        if not torch.isfinite(x).all():
            raise GshoiError("x_noisy contains NaN or inf values: check the input poses and representation")
        t0 = self._check_t0(t0)
        net = _unwrap(model)
        was_training = net.training if hasattr(net, "training") else False
        if hasattr(net, "eval"):
            net.eval()
        try:
            z = getattr(net, "normalize", _identity)(x)
            B = z.shape[0]
            zs = z.repeat(seeds, *([1] * (z.dim() - 1)))  # [S*B, ...]
            if _is_conditional(model):
                start = zs.new_zeros((*zs.shape[:3], 3))  # the input's own correction
                eps_model, denorm = _EpsOfX0(self, model, zs), net.denormalize_residual
            else:
                start, eps_model, denorm = zs, model, getattr(net, "denormalize", _identity)
            z_t = self.q_sample(start, t0, randn_like(start, generator))
            if sampler == "ddpm":
                z0 = self.sample_ddpm(eps_model, z_t, t0, generator)
            else:
                z0 = self.sample_ddim(eps_model, z_t, t0, steps, generator, eta=eta)
            z0 = z0.reshape(seeds, B, *z0.shape[1:]).mean(0)
            out = denorm(z0)
        finally:
            if was_training:
                net.train()
        return out[0] if single else out


def _unwrap(model):
    """The module inside a DistributedDataParallel wrapper (or the model itself)."""
    return getattr(model, "module", model)
