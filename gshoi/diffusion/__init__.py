"""GeneOH-style diffusion denoiser of hand-object representations.

``DenoiserNet`` (a transformer over (frame, joint) tokens with pooled anchor sets),
``GaussianDiffusion`` (linear schedule, ε-prediction, DDPM and DDIM samplers, ``denoise``),
``train_diffusion`` (AdamW, EMA, checkpoints, resume, DDP) and safetensors checkpoints.
"""

from .checkpoint import load_checkpoint, read_config, save_checkpoint
from .model import DenoiserNet, ModelConfig
from .schedule import GaussianDiffusion
from .train import TrainConfig, train_diffusion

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


def load_diffusion(directory, device=None):
    """(model, GaussianDiffusion, config) of a checkpoint directory, ready for ``denoise``."""
    model, cfg = load_checkpoint(directory, device=device)
    return model, GaussianDiffusion.from_config(cfg.get("diffusion", {})), cfg
