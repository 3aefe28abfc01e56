"""Live, frame-by-frame denoising with a conditional network (issue 15, item 4).

:class:`OnlineDenoiser` takes one noisy keypoint frame [21, 3] at a time and returns its
denoised version at once, using only that frame and the ``W − 1`` before it: the network sees
a window that *ends* at the present frame, and the present frame's correction is used. That is
causal whatever the network's attention: the last frame of every training window had no
later frames either. Per frame it:

1. appends the frame to a ring of the last W frames (at the start of a track the first
   frame is repeated in front, so the window is always full). Frames given with their time
   ``t`` (a tracker at any rate) are kept for the window's span, and the window is sampled
   from them at the checkpoint's frame rate (``fps``, the training data's), by linear
   interpolation, ending at the newest frame;
2. selects anchors (paper Eq. 5) from the window every ``reselect_every`` frames and keeps
   them in between (the selection is the costly part of building the features);
3. encodes the window with the checkpoint's representation (the anchor representation is
   the live default: J2GS renders thousands of joint cameras per window);
4. runs the network once (one DDIM step from ``t0``, the checkpoint's inference setting) from
   the same starting noise every frame, and adds ``gain`` × the predicted correction of the
   last frame to it. The same noise makes the output a deterministic function of the window: on the
   shipped ``anchor`` checkpoint's validation tracks (tracker noise) a new draw per frame gave
   the same MPJPE (8.58 against 8.61 mm) at twice the jitter (5.2 against 2.4 m/s²).

``gain`` (default: the checkpoint's ``inference.online_gain``, else 1) scales the correction.
A network trained on strong noise over-corrects a milder one: the v1 ``anchor`` (trained on
paper and tracker noise) has 0.6, chosen on its validation tracks with tracker noise by
``python bench/online_gain.py --write`` (8.17 mm at gain 1, 7.49 at 0.6, the IK alone 8.68);
``anchor_v2`` has 1.0.

The default checkpoint (:data:`ONLINE_DEFAULT`) is the shipped ``anchor_v2``, trained on
benchmark v2: replayed live through the teleop loop on 64 of v2's test tracks with tracker
noise it gave 10.88 mm against 14.82 for the v1 ``anchor`` and 15.90 for a One Euro filter
tuned on the train split (``bench/teleop_online.py``, docs/teleop.md). Both are bidirectional:
used this way the v1 ``anchor`` beat the causally trained ``anchor_causal`` (``gshoi train
--causal``, each frame attending only to itself and earlier ones) by 0.9 mm on its validation
tracks (8.61 against 9.54 mm; the input is 9.02): a causal mask takes from the present frame
what the earlier frames learned from the frames after them inside the window.

There is no pose fit and no GDP here: the teleop loop's streaming IK and its own safety layers
come after it. ``bench/denoise.py`` measures the per-frame time.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

from gshoi.errors import GshoiError, ShapeError

__all__ = ["ONLINE_DEFAULT", "OnlineDenoiser"]

#: The shipped checkpoint the online mode uses when none is given (module docstring).
ONLINE_DEFAULT = "anchor_v2"

log = logging.getLogger(__name__)


class OnlineDenoiser:
    """Causal per-frame denoising near one object (module docstring).

    >>> live = OnlineDenoiser(object_gaussians)            # the shipped anchor_v2 checkpoint
    >>> clean = live.step(noisy_keypoints)                  # [21, 3] in → [21, 3] out
    """

    def __init__(
        self,
        gaussians,
        checkpoint: str | Path | None = None,
        *,
        t0: int | None = None,
        reselect_every: int = 10,
        seed: int = 0,
        device: str | torch.device = "cpu",
        fps: float | None = None,
        gain: float | None = None,
    ) -> None:
        from gshoi.denoiser import resolve_checkpoint
        from gshoi.diffusion import load_diffusion
        from gshoi.reprs import get_representation

        path = resolve_checkpoint(checkpoint, ONLINE_DEFAULT)
        self.device = torch.device(device)
        self.model, self.diffusion, cfg = load_diffusion(path, device=self.device)
        if not getattr(self.model, "conditional", False):
            raise GshoiError(
                f"{path} is an unconditional prior; online denoising needs a conditional checkpoint "
                f"(the default, shipped:{ONLINE_DEFAULT}, or one from `gshoi train --noise ...`)"
            )
        rcfg = dict(cfg.get("representation", {}))
        self.repr = get_representation(**rcfg.get("config", {"name": rcfg.get("name")}))
        self.window = int(self.model.cfg.frames)
        trained_fps = (rcfg.get("pairs") or {}).get("fps", 30.0)  # the training data's frame rate
        self.fps = float(fps if fps is not None else trained_fps)
        if not self.fps > 0:
            raise GshoiError(f"fps must be positive, got {self.fps}")
        inference = cfg.get("inference") or {}
        self.t0 = int(t0 if t0 is not None else inference.get("t0", self.diffusion.T - 1))
        self.gain = float(gain if gain is not None else inference.get("online_gain", 1.0))
        if not 0.0 <= self.gain <= 2.0:
            raise GshoiError(f"gain must be in [0, 2], got {self.gain}")
        if reselect_every < 1:
            raise GshoiError(f"reselect_every must be >= 1, got {reselect_every}")
        self.reselect_every = int(reselect_every)
        self.gaussians = gaussians.to(device=self.device, dtype=torch.float32)
        self.checkpoint = path
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        """Forget the past frames (a new track, or the hand left and came back); the same frames
        after a reset give the same output."""
        self._gen = torch.Generator().manual_seed(self._seed)
        self._frames: deque[torch.Tensor] = deque(maxlen=self.window)
        self._timed: deque[tuple[float, torch.Tensor]] = deque()
        self._anchors: torch.Tensor | None = None
        self._since = 0
        self.frames_done = 0
        self.seconds = 0.0

    def _window_at(self, t: float, kp: torch.Tensor) -> torch.Tensor:
        """The W-frame window ending at time t, sampled at ``fps`` from the timed frames [W, 21, 3]."""
        hist = self._timed
        if hist and t <= hist[-1][0]:
            raise GshoiError(f"frame times must increase: got {t} after {hist[-1][0]}")
        hist.append((t, kp))
        span = (self.window - 1) / self.fps
        while len(hist) > 2 and hist[1][0] <= t - span:
            hist.popleft()
        if len(hist) == 1:  # the first frame: held over the whole window
            return kp.expand(self.window, *kp.shape).clone()
        times = np.array([h[0] for h in hist])
        frames = torch.stack([h[1] for h in hist])  # [H, 21, 3]
        want = t - (self.window - 1 - np.arange(self.window)) / self.fps
        want = np.clip(want, times[0], times[-1])  # before the first frame: the first frame
        j = np.clip(np.searchsorted(times, want, side="right"), 1, len(times) - 1)
        t0, t1 = times[j - 1], times[j]
        w = torch.as_tensor(np.clip((want - t0) / np.maximum(t1 - t0, 1e-12), 0.0, 1.0), dtype=frames.dtype)
        return frames[j - 1] + w[:, None, None] * (frames[j] - frames[j - 1])

    def step(self, keypoints, t: float | None = None) -> np.ndarray:
        """Denoise one frame: keypoints [21, 3] (object frame, metres) → [21, 3] float64.

        ``t`` (s): the frame's time, for frames that do not come at ``fps`` (module docstring);
        without it every frame is one step of ``1 / fps``. Use one way for a whole track.
        """
        kp = torch.as_tensor(np.asarray(keypoints, dtype=np.float32))
        if kp.shape != (21, 3):
            raise ShapeError(
                f"OnlineDenoiser.step takes one frame of keypoints [21, 3], got {tuple(kp.shape)}"
            )
        if not bool(torch.isfinite(kp).all()):
            raise GshoiError("the frame's keypoints contain NaN or Inf; skip the frame or reset()")
        clock = time.perf_counter()
        kp = kp.to(self.device)
        if t is not None:
            J = self._window_at(float(t), kp)
        else:
            if not self._frames:
                self._frames.extend([kp] * self.window)
            else:
                self._frames.append(kp)
            J = torch.stack(list(self._frames))  # [W, 21, 3]
        with torch.no_grad():
            if self._anchors is None or self._since >= self.reselect_every:
                ctx = self.repr.context(J, self.gaussians, generator=self._gen)
                self._anchors, self._since = ctx.anchor_idx, 0
            else:
                ctx = self.repr.context(J, self.gaussians, anchor_idx=self._anchors)
            self._since += 1
            x = self.repr.encode(J, ctx)[None]  # [1, W, 21, A, C]
            g = torch.Generator().manual_seed(self._seed)  # the same noise every frame (docstring)
            delta = self.diffusion.denoise(self.model, x, t0=self.t0, sampler="ddim", steps=1, generator=g)
        out = (J[-1] + self.gain * delta[0, -1]).double().cpu().numpy()
        self.frames_done += 1
        self.seconds += time.perf_counter() - clock
        return out

    def run(self, keypoints) -> np.ndarray:
        """Denoise a whole track causally, frame by frame: [F, 21, 3] → [F, 21, 3] (resets first)."""
        kp = np.asarray(keypoints)
        if kp.ndim != 3 or kp.shape[1:] != (21, 3):
            raise ShapeError(f"keypoints must be [F, 21, 3], got {kp.shape}")
        self.reset()
        return np.stack([self.step(f) for f in kp]) if len(kp) else np.zeros((0, 21, 3))
