"""Pose tracks: one hand's pose sequence near one object, stored as ``.npz``.

Keys (docs/formats.md): ``global_orient [F,3]``, ``finger_pose [F,15,3]``, ``trans [F,3]``,
``shape [S]``, ``keypoints [F,21,3]`` (derived, for convenience), ``hand_model`` (str),
``object_id`` (str), ``fps`` (float); gshoi also writes ``side`` (str) and
``format_version`` (int). Everything is in the object's canonical frame, metres, radians.
Files are written and read without pickle.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from gshoi.errors import FileFormatError
from gshoi.io import atomic_path, load_npz

FORMAT_VERSION = 1
_ARRAYS = {
    "global_orient": (3,),
    "finger_pose": (15, 3),
    "trans": (3,),
    "keypoints": (21, 3),
}


@dataclass
class PoseTrack:
    """F frames of one hand. Arrays are float32 numpy; use :attr:`pose` for torch."""

    global_orient: np.ndarray  # [F, 3] axis-angle
    finger_pose: np.ndarray  # [F, 15, 3] axis-angle, MANO joint order 1…15
    trans: np.ndarray  # [F, 3]
    shape: np.ndarray  # [S]
    keypoints: np.ndarray  # [F, 21, 3] MediaPipe order
    hand_model: str = "openhand"
    object_id: str = ""
    fps: float = 30.0
    side: str = "right"
    extras: dict[str, np.ndarray] = field(default_factory=dict)  # e.g. tracker keypoints

    def __post_init__(self) -> None:
        F = len(self.global_orient)
        for key, tail in _ARRAYS.items():
            arr = np.asarray(getattr(self, key), dtype=np.float32)
            if arr.shape != (F, *tail):
                raise FileFormatError(
                    f"pose track field {key!r} must be [{F}, {', '.join(map(str, tail))}], got {arr.shape}"
                )
            setattr(self, key, arr)
        self.shape = np.asarray(self.shape, dtype=np.float32).reshape(-1)
        if self.side not in ("right", "left"):
            raise FileFormatError(f"pose track side must be 'right' or 'left', got {self.side!r}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise FileFormatError(f"pose track fps must be positive, got {self.fps}")

    def __len__(self) -> int:
        return len(self.global_orient)

    @property
    def pose(self) -> torch.Tensor:
        """[F, 16, 3] axis-angle (global orientation first) as a float32 tensor."""
        return torch.from_numpy(np.concatenate([self.global_orient[:, None], self.finger_pose], 1))

    def frames(self, which: str | int | slice) -> PoseTrack:
        """A sub-track: ``"all"``, ``"last"``, an index or a slice."""
        if which == "all":
            return self
        sel = slice(len(self) - 1, None) if which == "last" else which
        if isinstance(sel, int):
            sel = slice(sel, sel + 1 if sel != -1 else None)
        extras = {k: v[sel] for k, v in self.extras.items()}
        return replace(
            self,
            global_orient=self.global_orient[sel],
            finger_pose=self.finger_pose[sel],
            trans=self.trans[sel],
            keypoints=self.keypoints[sel],
            extras=extras,
        )

    @classmethod
    def from_pose(
        cls,
        hand,
        pose: torch.Tensor,
        trans: torch.Tensor,
        shape: torch.Tensor | None = None,
        **meta,
    ) -> PoseTrack:
        """Build a track from a hand model and pose [F, 16, 3], trans [F, 3], shape [S]."""
        shape = torch.zeros(hand.shape_dim) if shape is None else shape
        with torch.no_grad():
            kp = hand.forward(pose, trans, shape).keypoints
        meta.setdefault("hand_model", getattr(hand, "name", "openhand"))
        meta.setdefault("side", getattr(hand, "side", "right"))
        p = pose.detach().cpu().numpy()
        return cls(
            p[:, 0],
            p[:, 1:],
            trans.detach().cpu().numpy(),
            shape.detach().cpu().numpy(),
            kp.cpu().numpy(),
            **meta,
        )

    def save(self, path: str | Path) -> Path:
        """Write the track as ``.npz`` (atomically: a reader never sees a partial file); returns the
        path written (``.npz`` is appended to a path without it, as :func:`numpy.savez` does)."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays = {k: getattr(self, k) for k in (*_ARRAYS, "shape")}
        arrays.update({f"extra_{k}": np.asarray(v) for k, v in self.extras.items()})
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(
                fh,
                format_version=np.array(FORMAT_VERSION),
                hand_model=np.array(self.hand_model),
                object_id=np.array(self.object_id),
                fps=np.array(self.fps, dtype=np.float64),
                side=np.array(self.side),
                **arrays,
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> PoseTrack:
        path = Path(path)
        data = load_npz(path, "pose track")
        missing = [k for k in (*_ARRAYS, "shape") if k not in data]
        if missing:
            raise FileFormatError(f"{path}: pose track lacks {missing}; expected keys {[*_ARRAYS, 'shape']}")
        version = int(data.get("format_version", FORMAT_VERSION))
        if version > FORMAT_VERSION:
            raise FileFormatError(
                f"{path}: pose track format {version} is newer than this gshoi ({FORMAT_VERSION})"
            )
        for k in (*_ARRAYS, "shape"):
            if not np.isfinite(data[k]).all():
                raise FileFormatError(f"{path}: field {k!r} contains NaN or Inf")
        try:
            return cls(
                **{k: data[k] for k in (*_ARRAYS, "shape")},
                hand_model=str(data.get("hand_model", "openhand")),
                object_id=str(data.get("object_id", "")),
                fps=float(data.get("fps", 30.0)),
                side=str(data.get("side", "right")),
                extras={k[6:]: v for k, v in data.items() if k.startswith("extra_")},
            )
        except FileFormatError as exc:
            raise FileFormatError(f"{path}: {exc}") from exc
