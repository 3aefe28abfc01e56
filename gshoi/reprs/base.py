"""The interface every hand–object representation implements (docs/architecture.md, "Extending").

A representation turns a window of hand joints ``[F, 21, 3]`` (object frame, metres) into
per-(frame, joint, anchor) features ``x [F, 21, A, C]`` that the diffusion model denoises,
and back. Two steps:

* :meth:`Representation.context` fixes everything that is *not* diffused: the anchors
  (Eq. 5, drawn from the joints it is given — the noisy input at inference, the clean
  joints in training) and, for J2GS, the surface points seen from those joints.
* :meth:`Representation.encode` / :meth:`Representation.decode` map joints ↔ features
  given a context; ``decode(encode(J, ctx), ctx) == J`` for any J (float tolerance).

Features are divided by fixed length constants (never data statistics) so training and
inference see the same scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor

from gshoi.errors import GshoiError, ShapeError

__all__ = ["NUM_JOINTS", "ReprContext", "Representation", "check_joints", "gaussians_like"]

NUM_JOINTS = 21


@dataclass
class ReprContext:
    """What encode/decode need besides the joints. Tensors live on the joints' device.

    Shapes: F frames, A anchors, P = H·W pixels per joint camera (J2GS only).
    """

    joints: Tensor  # [F, 21, 3] the joints the context was built from
    anchor_idx: Tensor  # [A] long, indices into the object Gaussians
    anchors: Tensor  # [A, 3] anchor Gaussian centres
    normals: Tensor  # [A, 3] unit anchor normals
    near_count: int = 0  # how many Gaussians were within t_c of the trajectory (Eq. 5)
    # J2GS only (None for the anchor baseline):
    points: Tensor | None = None  # [F, 21, A, P, 3] unprojected surface points (P = J where no hit)
    hit: Tensor | None = None  # [F, 21, A, P] bool, pixel rendered something
    surface: Tensor | None = None  # [F, 21, A, 3] mean of hit points (anchor centre if no hit)
    hit_frac: Tensor | None = None  # [F, 21, A] fraction of pixels with a hit
    weights: Tensor | None = None  # [F, 21, A] decode weights over anchors (sum to 1)
    extras: dict[str, Any] = field(default_factory=dict)  # timings, etc.

    @property
    def frames(self) -> int:
        return int(self.joints.shape[0])

    @property
    def num_anchors(self) -> int:
        return int(self.anchor_idx.shape[0])

    def to(self, device=None, dtype: torch.dtype | None = None) -> ReprContext:
        """Copy to another device/dtype (floating tensors only change dtype)."""

        def conv(t):
            if not isinstance(t, Tensor):
                return t
            return t.to(device=device, dtype=dtype if t.is_floating_point() else None)

        kw = {f.name: conv(getattr(self, f.name)) for f in fields(self) if f.name != "extras"}
        return ReprContext(**kw, extras=dict(self.extras))


@runtime_checkable
class Representation(Protocol):
    """A joints ↔ features map behind ``get_representation(name, **cfg)``."""

    name: str
    channels: int  # C
    num_anchors: int  # A

    @property
    def config(self) -> dict[str, Any]:
        """JSON-able; ``get_representation(**config)`` rebuilds an equal representation."""
        ...

    def context(self, joints: Tensor, gaussians, *, generator: torch.Generator | None = None,
                anchor_idx: Tensor | None = None) -> ReprContext: ...  # fmt: skip

    def encode(self, joints: Tensor, ctx: ReprContext) -> Tensor: ...

    def decode(self, x: Tensor, ctx: ReprContext) -> Tensor: ...


def check_joints(joints: Tensor, what: str = "joints") -> Tensor:
    """Validate a joint window [F, 21, 3] (finite floats); returns it as a floating tensor."""
    if not isinstance(joints, Tensor):
        joints = torch.as_tensor(joints)
    if joints.ndim != 3 or tuple(joints.shape[1:]) != (NUM_JOINTS, 3) or joints.shape[0] == 0:
        raise ShapeError(f"{what} must have shape [F, 21, 3] with F ≥ 1, got {tuple(joints.shape)}")
    if not joints.is_floating_point():
        joints = joints.float()
    if not bool(torch.isfinite(joints).all()):
        raise GshoiError(f"{what} contains NaN or Inf values")
    return joints


def check_features(x: Tensor, ctx: ReprContext, channels: int) -> None:
    expect = (ctx.frames, NUM_JOINTS, ctx.num_anchors, channels)
    if tuple(x.shape) != expect:
        raise ShapeError(f"features must have shape [F, 21, A, C] = {list(expect)}, got {tuple(x.shape)}")


def gaussians_like(gaussians, like: Tensor):
    """The object Gaussians on ``like``'s device and dtype (the device follows the joints)."""
    if gaussians.means.ndim != 2:
        raise ShapeError(
            f"object Gaussians must be unbatched [N, 3], got means {tuple(gaussians.means.shape)}"
        )
    if gaussians.means.shape[0] == 0:
        raise GshoiError("the object has no Gaussians; anchors need at least one")
    if gaussians.means.device == like.device and gaussians.means.dtype == like.dtype:
        return gaussians
    return gaussians.to(device=like.device, dtype=like.dtype)


def window_starts(F: int, window: int = 10, stride: int = 5, *, partial: bool = False) -> list[int]:
    """First frames of the windows of a sequence of F frames: 0, stride, …, plus F − window.

    The last window always ends with the sequence, so no frame is left out. A sequence
    shorter than ``window`` has no windows, unless ``partial`` (inference: one window at 0
    that the caller pads, e.g. by repeating the last frame).
    """
    if window < 1 or stride < 1:
        raise GshoiError(f"window and stride must be ≥ 1, got {window}, {stride}")
    if F < window:
        return [0] if partial and F > 0 else []
    starts = list(range(0, F - window + 1, stride))
    if starts[-1] != F - window:
        starts.append(F - window)
    return starts
