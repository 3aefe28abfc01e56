"""The denoiser's inference settings, importable without torch (the CLI shows their defaults)."""

from __future__ import annotations

from dataclasses import dataclass

from gshoi.errors import GshoiError

__all__ = ["FIT_SHAPES", "FIT_SMOOTHNESS", "GDP_METHODS", "SAMPLERS", "DenoiseConfig"]

GDP_METHODS = ("off", "paper", "fast")
#: t0 and DDIM steps for checkpoints that record no inference setting (the unconditional priors).
DEFAULT_T0, DEFAULT_STEPS = 300, 10
#: Pose-fit smoothness (trans, rot, fingers) for checkpoints that record none.
DEFAULT_SMOOTH = {"trans": 30.0, "rot": 10.0, "fingers": 10.0}
SAMPLERS = ("ddim", "ddpm")
FIT_SMOOTHNESS = ("metric", "legacy")
FIT_SHAPES = ("track", "joints")


@dataclass
class DenoiseConfig:
    """Inference settings (defaults measured on the benchmark; see docs/denoise.md)."""

    # Diffusion start step and DDIM steps; None: the checkpoint's own "inference" setting (chosen
    # on its validation split when it was trained), else DEFAULT_T0 / DEFAULT_STEPS.
    t0: int | None = None
    sampler: str = "ddim"
    steps: int | None = None
    seeds: int = 1
    # Frames per window and the step between windows; None: the checkpoint's training window
    # (its model's frames), and half of the window.
    window: int | None = None
    stride: int | None = None
    gdp: str = "fast"
    # The hand push after GDP (gshoi.gdp.push): translate the hand out of the object where GDP's
    # finger bending cannot (palm, thumb base); chosen on the validation split (docs/denoise.md).
    push: bool = True
    # Contact closing after GDP (gshoi.gdp.close): curl the fingers the fitted estimate says
    # touch, and that end within 5 mm of the object, back onto it (docs/denoise.md).
    close: bool = False
    # Scale of the conditional network's correction (noisy + gain · Δ). None: the checkpoint's
    # "inference" "gain", else 1. A network trained on paper and tracker noise together
    # over-corrects tracker noise alone; docs/denoise.md has the measured gains.
    gain: float | None = None
    fit_iterations: int = 30
    # Pose-fit smoothness (gshoi.hand.fit.Smoothness). "metric": per-group, dimensionless
    # weights on the keypoint motion each parameter causes, over the p-th frame difference
    # (smooth_order); "legacy": the original single weight smooth_weight on the raw
    # parameters' first differences (the ablation). Chosen on train sequences (docs/denoise.md).
    # None: the checkpoint's "inference" "fit" setting (chosen on its validation sequences), else
    # DEFAULT_SMOOTH (chosen for the first priors on train sequences).
    fit_smoothness: str = "metric"
    smooth_trans: float | None = None
    smooth_rot: float | None = None
    smooth_fingers: float | None = None
    smooth_order: int = 2
    smooth_weight: float = 0.3  # legacy only
    # The hand shape the pose fit uses: "track" keeps the input's (exact where the tracker's
    # calibration is); "joints" measures the bone lengths of the denoised joints
    # (gshoi.hand.fit.calibrate_shape), for trackers whose hand lengths are off (the benchmark's
    # tracker noise: better there, slightly worse on paper noise; docs/denoise.md has the numbers).
    fit_shape: str = "track"
    diffusion: bool = True  # False: skip representation, diffusion and fit (GDP alone)
    refine: int = 0  # J2GS: rebuild the surface points at the decoded joints and decode again
    threads: int | None = 1  # torch CPU threads during a call (restored after); None: leave as is
    seed: int = 0

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise GshoiError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if self.fit_smoothness not in FIT_SMOOTHNESS:
            raise GshoiError(f"fit_smoothness must be one of {FIT_SMOOTHNESS}, got {self.fit_smoothness!r}")
        if self.fit_shape not in FIT_SHAPES:
            raise GshoiError(f"fit_shape must be one of {FIT_SHAPES}, got {self.fit_shape!r}")
        if self.smooth_order not in (1, 2):
            raise GshoiError(f"smooth_order must be 1 or 2, got {self.smooth_order}")
        given = [v for v in (self.smooth_trans, self.smooth_rot, self.smooth_fingers) if v is not None]
        if min([*given, self.smooth_weight]) < 0:
            raise GshoiError("smoothness weights must be >= 0")
        if self.gain is not None and not 0.0 <= self.gain <= 2.0:
            raise GshoiError(f"gain must be in [0, 2], got {self.gain}")
        if self.gdp not in GDP_METHODS:
            raise GshoiError(f"gdp must be one of {GDP_METHODS}, got {self.gdp!r}")
        if self.t0 is not None and not 0 <= self.t0 < 1000:
            raise GshoiError(f"t0 must be in [0, 1000), got {self.t0}")
        if (self.steps is not None and self.steps < 1) or self.seeds < 1 or self.fit_iterations < 1:
            raise GshoiError("steps, seeds and fit_iterations must be >= 1")
        if (self.window is not None and self.window < 1) or (self.stride is not None and self.stride < 1):
            raise GshoiError(
                f"window and stride must be >= 1, got window {self.window}, stride {self.stride}"
            )
        if self.window is not None and self.stride is not None and self.stride > self.window:
            raise GshoiError(f"need stride <= window, got stride {self.stride}, window {self.window}")
