"""The One Euro filter (Casiez, Roussel and Vogel, CHI 2012): speed-adaptive low-pass smoothing.

For each sample x at time t (period dt since the previous one):

    α(fc)  = 1 / (1 + τ/dt),  τ = 1 / (2π fc)            (a first-order low-pass step)
    ẋ      = (x − x̂⁻) / dt,   ẋ̂ = ẋ̂⁻ + α(d_cutoff) (ẋ − ẋ̂⁻)
    fc     = min_cutoff + β |ẋ̂|
    x̂      = x̂⁻ + α(fc) (x − x̂⁻)

Slow motion is smoothed hard (the cutoff stays near ``min_cutoff``), fast motion barely lags
(β raises the cutoff with speed). The first sample passes unchanged. The filter works
elementwise on arrays of any shape. A sample with dt ≤ 0 (a repeated timestamp) or a
non-finite value leaves the state alone and returns the last output, so one bad frame never
poisons the filter. :class:`HandOneEuro` filters hand keypoints the way VR hand tracking does
(Meta's Interaction SDK: min_cutoff 0.5 Hz, β 5.0 on the wrist, β 1.0 on the fingers).
"""

from __future__ import annotations

import math

import numpy as np

from gshoi.errors import GshoiError


def smoothing_factor(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray | float:
    """α of a first-order low-pass step of ``dt`` s at cutoff ``cutoff_hz``: 1 / (1 + τ/dt)."""
    tau = 1.0 / (2.0 * math.pi * np.asarray(cutoff_hz, dtype=np.float64))
    return 1.0 / (1.0 + tau / dt)


class OneEuroFilter:
    """One Euro filter for a signal of fixed shape (elementwise).

    Args:
        min_cutoff: cutoff (Hz) at zero speed; lower is smoother and laggier.
        beta: speed coefficient (s per unit of the signal); 0 makes it a fixed low-pass.
        d_cutoff: cutoff (Hz) of the derivative's low-pass.
    """

    def __init__(self, min_cutoff: float = 0.5, beta: float = 0.0, d_cutoff: float = 1.0) -> None:
        for name, v, lo in (("min_cutoff", min_cutoff, 0.0), ("d_cutoff", d_cutoff, 0.0)):
            if not (math.isfinite(v) and v > lo):
                raise GshoiError(f"One Euro {name} must be a positive number (Hz), got {v!r}")
        if not (math.isfinite(beta) and beta >= 0):
            raise GshoiError(f"One Euro beta must be ≥ 0, got {beta!r}")
        self.min_cutoff = float(min_cutoff)
        self.beta = float(beta)
        self.d_cutoff = float(d_cutoff)
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next sample passes unchanged."""
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None
        self._t: float | None = None

    def __call__(self, x: np.ndarray | float, t: float) -> np.ndarray:
        """Filter sample ``x`` taken at time ``t`` (s); returns the filtered value (a new array)."""
        x = np.asarray(x, dtype=np.float64)
        if self._x is not None and x.shape != self._x.shape:
            raise GshoiError(f"One Euro filter: sample shape {x.shape} differs from {self._x.shape}")
        if not (np.isfinite(x).all() and math.isfinite(t)):
            if self._x is None:
                return x.copy()
            return self._x.copy()
        if self._x is None or self._t is None:
            self._x, self._dx, self._t = x.copy(), np.zeros_like(x), float(t)
            return x.copy()
        dt = float(t) - self._t
        if dt <= 0:
            return self._x.copy()
        dx = (x - self._x) / dt
        self._dx = self._dx + smoothing_factor(self.d_cutoff, dt) * (dx - self._dx)
        cutoff = self.min_cutoff + self.beta * np.abs(self._dx)
        self._x = self._x + smoothing_factor(cutoff, dt) * (x - self._x)
        self._t = float(t)
        return self._x.copy()


class HandOneEuro:
    """One Euro on [21, 3] hand keypoints: the wrist position (β_wrist) and the wrist-relative
    finger keypoints (β_fingers) are filtered apart, so that moving the arm fast does not let
    the fingers lag behind the wrist."""

    def __init__(
        self,
        min_cutoff: float = 0.5,
        beta_wrist: float = 5.0,
        beta_fingers: float = 1.0,
        d_cutoff: float = 1.0,
    ) -> None:
        self.wrist = OneEuroFilter(min_cutoff, beta_wrist, d_cutoff)
        self.fingers = OneEuroFilter(min_cutoff, beta_fingers, d_cutoff)

    def reset(self) -> None:
        self.wrist.reset()
        self.fingers.reset()

    def __call__(self, keypoints: np.ndarray, t: float) -> np.ndarray:
        kp = np.asarray(keypoints, dtype=np.float64)
        w = self.wrist(kp[0], t)
        rel = self.fingers(kp[1:] - kp[0], t)
        return np.concatenate([w[None], w + rel])
