"""GeneOH-style diffusion denoiser of hand-object representations.

``DenoiserNet`` (a transformer over (frame, joint) tokens with pooled anchor sets),
``GaussianDiffusion`` (linear schedule, ε-prediction, DDPM and DDIM samplers, ``denoise``),
``train_diffusion`` (AdamW, EMA, checkpoints, resume, DDP) and safetensors checkpoints.
"""

from gshoi.diffusion.config import ModelConfig, TrainConfig

__all__ = [
    "DenoiserNet",
    "GaussianDiffusion",
    "ModelConfig",
    "TrainConfig",
    "load_checkpoint",
    "load_diffusion",
    "read_config",
    "save_checkpoint",
    "train_diffusion",
]


_LAZY = {
    "DenoiserNet": "gshoi.diffusion.model",
    "GaussianDiffusion": "gshoi.diffusion.schedule",
    "load_checkpoint": "gshoi.diffusion.checkpoint",
    "read_config": "gshoi.diffusion.checkpoint",
    "save_checkpoint": "gshoi.diffusion.checkpoint",
    "train_diffusion": "gshoi.diffusion.train",
}


def __getattr__(name: str):  # torch-backed parts load on first use; the configs need no torch
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'gshoi.diffusion' has no attribute {name!r}")


def load_diffusion(directory, device=None):
    """(model, GaussianDiffusion, config) of a checkpoint directory, ready for ``denoise``."""
    from pathlib import Path

    from gshoi.diffusion.checkpoint import load_checkpoint
    from gshoi.diffusion.schedule import GaussianDiffusion
    from gshoi.errors import FileFormatError, GshoiError

    model, cfg = load_checkpoint(directory, device=device)
    try:
        diffusion = GaussianDiffusion.from_config(cfg.get("diffusion", {}))
    except GshoiError as exc:  # e.g. beta_start > beta_end
        raise FileFormatError(f"{Path(directory) / 'config.json'}: diffusion: {exc}") from exc
    return model, diffusion, cfg
