"""Honest baselines for the denoiser: the same job without the network or the object.

* :func:`lowpass_baseline`: an object-agnostic Gaussian low-pass of the noisy keypoints along
  time (:func:`lowpass_keypoints`), then the denoiser's pose fit;
* :func:`fit_baseline`: the denoiser's pose fit of the noisy keypoints themselves.

Both take the pose fit as a callable ``fit(joints [F, 21, 3], track) -> PoseTrack``, normally
:meth:`gshoi.denoiser.Denoiser.fit` (``gshoi.hand.fit.fit_pose`` warm-started from the track,
with the checkpoint's smoothness and iterations), so that a baseline differs from the denoiser
only by what replaces the network. :class:`Baseline` wraps one with the denoiser's call shape
(``baseline(track, gaussians) -> DenoiseResult``) for :func:`gshoi.denoiser.denoise_split` and
``gshoi denoise --method lowpass|fit``. Neither runs GDP.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from gshoi.errors import GshoiError

if TYPE_CHECKING:  # (torch is imported where used: the CLI registers --method without it)
    import torch

    from gshoi.data.track import PoseTrack

#: ``gshoi denoise --method`` choices: the denoiser and the two baselines.
METHODS = ("denoiser", "lowpass", "fit")
#: Default σ of the low-pass, in frames.
DEFAULT_SIGMA = 3.0
Fit = Callable[["torch.Tensor", "PoseTrack"], "PoseTrack"]


def fill_missing(keypoints: np.ndarray) -> np.ndarray:
    """keypoints: [F, ...] with NaN/Inf for missing values → float64 copy, each coordinate's gaps
    filled by linear interpolation over frames (held constant before the first / after the last
    observation). A coordinate never observed stays NaN."""
    kp = np.array(keypoints, dtype=np.float64)
    flat = kp.reshape(len(kp), -1)
    ok = np.isfinite(flat)
    frames = np.arange(len(kp))
    for c in np.flatnonzero(~ok.all(0) & ok.any(0)):
        flat[:, c] = np.interp(frames, frames[ok[:, c]], flat[ok[:, c], c])
    flat[~np.isfinite(flat)] = np.nan
    return flat.reshape(kp.shape)


def lowpass_keypoints(
    keypoints: np.ndarray, sigma: float = DEFAULT_SIGMA, *, edges: str = "reflect"
) -> np.ndarray:
    """keypoints: [F, 21, 3] (or any [F, ...]) → the Gaussian low-pass along frames, float64.

    ``sigma`` in frames (0: no smoothing); ``edges``: "reflect" (the track mirrored about its
    ends, so a linear motion stays on its line up to the last frames) or "nearest" (the end
    frames held). Missing values (NaN/Inf: dropped frames, lost keypoints) are filled by
    :func:`fill_missing` first, so they never spread into their neighbours.
    """
    from scipy.ndimage import gaussian_filter1d

    if not (np.isfinite(sigma) and sigma >= 0):
        raise GshoiError(f"low-pass sigma must be a number of frames >= 0, got {sigma}")
    if edges not in ("reflect", "nearest"):
        raise GshoiError(f"low-pass edges must be 'reflect' or 'nearest', got {edges!r}")
    kp = fill_missing(keypoints)
    if sigma == 0 or len(kp) < 2:
        return kp
    return gaussian_filter1d(kp, float(sigma), axis=0, mode=edges)


def _fit(track: PoseTrack, joints: np.ndarray, fit: Fit) -> PoseTrack:
    import torch

    if not np.isfinite(joints).any():
        raise GshoiError("the track has no finite keypoint to fit a hand to")
    return fit(torch.as_tensor(joints).float(), track).with_object_motion(track)


def lowpass_baseline(
    track: PoseTrack, fit: Fit, sigma: float = DEFAULT_SIGMA, *, edges: str = "reflect", frame: str = "object"
) -> PoseTrack:
    """The pose fit of the low-passed keypoints of ``track`` (see :func:`lowpass_keypoints`).

    ``frame``: where the keypoints are smoothed. "object" (the track's own frame: the object's
    motion, which the virtual scene knows, is taken out first) or "world" (what a tracker
    reports: a smoother that knows nothing of the object blurs the carried hand's motion too),
    mapped back to the object frame afterwards. The two agree for a still object.
    """
    if frame == "object":
        kp = lowpass_keypoints(track.keypoints, sigma, edges=edges)
    elif frame == "world":
        kp = track.to_object(lowpass_keypoints(track.world_keypoints(), sigma, edges=edges))
    else:
        raise GshoiError(f"low-pass frame must be 'object' or 'world', got {frame!r}")
    return _fit(track, kp, fit)


def fit_baseline(track: PoseTrack, fit: Fit) -> PoseTrack:
    """The pose fit of the keypoints of ``track`` as they are (missing values are ignored by the fit)."""
    return _fit(track, np.asarray(track.keypoints), fit)


@dataclass
class Baseline:
    """A baseline with the denoiser's call shape, for the split loop and the CLI.

    ``method``: "lowpass" or "fit"; ``fit``: the pose fit (``Denoiser.fit``); ``settings``: what
    :meth:`describe` reports about the fit (``Denoiser.describe()``)."""

    method: str
    fit: Fit
    sigma: float = DEFAULT_SIGMA
    settings: dict[str, Any] | None = None
    uses_object: bool = False  # (denoise_split loads no object Gaussians for it)

    def __post_init__(self) -> None:
        if self.method not in ("lowpass", "fit"):
            raise GshoiError(f"baseline method must be 'lowpass' or 'fit', got {self.method!r}")
        lowpass_keypoints(np.zeros((1, 1)), self.sigma)  # checks sigma

    def __call__(self, track: PoseTrack, gaussians=None):
        """Run the baseline on a track; ``gaussians`` (the object) is not used."""
        from gshoi.denoiser import DenoiseResult

        t = time.perf_counter()
        lp = self.method == "lowpass"
        joints = lowpass_keypoints(track.keypoints, self.sigma) if lp else np.asarray(track.keypoints)
        out = _fit(track, joints, self.fit)
        # joints: what the fit was given (the denoiser's place for the network's joints)
        return DenoiseResult(out, out, joints, {"total_s": time.perf_counter() - t}, {})

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {"method": self.method, "gdp": "off"}
        if self.method == "lowpass":
            d.update(sigma_frames=self.sigma, edges="reflect")
        if self.settings is not None:
            d["fit_from"] = self.settings
        return d
