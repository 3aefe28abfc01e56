"""Network and training settings, importable without torch (the CLI shows their defaults)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from gshoi.errors import FileFormatError, GshoiError

__all__ = ["ModelConfig", "TrainConfig"]


#: Largest value of each ModelConfig size (far above any trained network; bounds what a config
#: file can make the loader allocate before the weights are compared with it).
_MODEL_BOUNDS = {
    "frames": 10_000,
    "joints": 1_000,
    "anchors": 10_000,
    "channels": 1_000,
    "width": 16_384,
    "layers": 256,
    "heads": 1_024,
    "ff": 65_536,
    "anchor_width": 16_384,
}


@dataclass
class ModelConfig:
    """Network sizes. ``anchors`` is the nominal A (the network accepts any A).

    ``conditional``: the network diffuses the joint correction Δ [F, 21, 3] that takes the noisy
    input to the clean joints, conditioned on the noisy input's features, and predicts x0 (issue
    15: trained on the corruptions it will meet, :mod:`gshoi.reprs.pairs`). ``causal`` (conditional
    only): each frame attends to itself and earlier frames only (the live model).
    """

    frames: int = 10
    joints: int = 21
    anchors: int = 25
    channels: int = 4
    width: int = 128
    layers: int = 4
    heads: int = 4
    ff: int = 256
    dropout: float = 0.0
    anchor_width: int = 32
    conditional: bool = False
    causal: bool = False

    def __post_init__(self) -> None:
        from gshoi.config import short_repr

        if self.causal and not self.conditional:
            raise ValueError("ModelConfig.causal needs conditional=True")
        if not isinstance(self.conditional, bool) or not isinstance(self.causal, bool):
            raise ValueError(
                f"ModelConfig.conditional and causal must be bools, got {short_repr(self.conditional)}, "
                f"{short_repr(self.causal)}"
            )

        for name, most in _MODEL_BOUNDS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= most:
                raise ValueError(f"ModelConfig.{name} must be an integer in [1, {most}], got {short_repr(v)}")
        if self.width % self.heads:
            raise ValueError(f"ModelConfig.width ({self.width}) must be divisible by heads ({self.heads})")
        d = self.dropout
        if isinstance(d, bool) or not isinstance(d, int | float) or not 0.0 <= d < 1.0:
            raise ValueError(f"ModelConfig.dropout must be in [0, 1), got {short_repr(d)}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """Build from a JSON dict; unknown keys are an error (a newer or foreign checkpoint)."""
        if not isinstance(d, dict):
            raise FileFormatError(f"model config must be a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise FileFormatError(f"model config has unknown keys {unknown}; known: {sorted(names)}")
        try:
            return cls(**d)
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"invalid model config: {exc}") from exc


@dataclass
class TrainConfig:
    """Optimisation settings. ``batch`` is the global batch (split across DDP ranks)."""

    steps: int = 10000
    batch: int = 32
    lr: float = 3e-4
    weight_decay: float = 0.01
    warmup: int = 200
    schedule: str = "cosine"  # "cosine" | "constant" (both after a linear warmup)
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    val_every: int = 500
    val_windows: int = 256
    val_timesteps: int = 8
    val_seed: int = 1234
    val_t0: int = 300  # pairs: the denoiser's t0 and DDIM steps when validation runs it
    val_steps: int = 10
    patience: int = 0  # validations without improvement before stopping early (0: never)
    ckpt_every: int = 1000
    log_every: int = 50
    seed: int = 0
    threads: int | None = None  # None: torch's default alone, cores // world_size under DDP
    normalize: bool = True
    init: str | None = None  # a checkpoint directory whose weights (and data scales) start a fresh run

    def __post_init__(self) -> None:
        if self.schedule not in ("cosine", "constant"):
            raise GshoiError(f"TrainConfig.schedule must be 'cosine' or 'constant', got {self.schedule!r}")
        for name in (
            "steps",
            "batch",
            "val_every",
            "ckpt_every",
            "log_every",
            "val_timesteps",
            "val_windows",
            "val_steps",
        ):
            if int(getattr(self, name)) < 1:
                raise GshoiError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if int(self.patience) < 0 or int(self.val_t0) < 0:
            raise GshoiError(
                f"TrainConfig.patience and val_t0 must be >= 0, got {self.patience}, {self.val_t0}"
            )
        if self.lr <= 0 or not 0 <= self.ema_decay < 1:
            raise GshoiError(
                f"TrainConfig needs lr > 0 and 0 <= ema_decay < 1, got {self.lr}, {self.ema_decay}"
            )
