"""Pose tracks: one hand's pose sequence near one object, stored as ``.npz``.

Keys (docs/formats.md): ``global_orient [F,3]``, ``finger_pose [F,15,3]``, ``trans [F,3]``,
``shape [S]``, ``keypoints [F,21,3]`` (derived, for convenience), ``hand_model`` (str),
``object_id`` (str), ``fps`` (float); gshoi also writes ``side`` (str) and
``format_version`` (int). The hand is in the object's canonical frame, metres, radians.
Format version 2 adds the object's own motion, per frame: ``object_rot [F,3]`` (axis-angle)
and ``object_trans [F,3]`` (metres), object frame -> world frame
(``x_world = R(object_rot) @ x_obj + object_trans``), and the interaction ``phase [F]``
(int8 index into :data:`PHASES`, -1 unknown). A version-1 file loads as a static object.
Files are written and read without pickle.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from gshoi.errors import FileFormatError, GshoiError
from gshoi.io import atomic_path, load_npz

FORMAT_VERSION = 2
#: Interaction phases; ``PoseTrack.phase`` holds an index into this tuple, -1 = unknown.
PHASES = ("approach", "close", "hold", "move", "release")
#: Largest magnitude of a stored value (metres, radians): anything beyond is a broken file.
MAX_ABS = 1e6
#: Highest frame rate a track may declare (Hz).
MAX_FPS = 10_000.0
_ARRAYS = {
    "global_orient": (3,),
    "finger_pose": (15, 3),
    "trans": (3,),
    "keypoints": (21, 3),
}
#: Version-2 per-frame object pose (object frame -> world frame), [F, 3] each.
_OBJECT_POSE = ("object_rot", "object_trans")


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
    object_rot: np.ndarray | None = None  # [F, 3] axis-angle, object -> world; None: zeros
    object_trans: np.ndarray | None = None  # [F, 3] metres, object -> world; None: zeros
    phase: np.ndarray | None = None  # [F] int8 index into PHASES, -1 unknown; None: not labelled

    def __post_init__(self) -> None:
        F = len(self.global_orient)
        for key, tail in _ARRAYS.items():
            arr = np.asarray(getattr(self, key), dtype=np.float32)
            if arr.shape != (F, *tail):
                raise FileFormatError(
                    f"pose track field {key!r} must be [{F}, {', '.join(map(str, tail))}] ({F} frames, as "
                    f"'global_orient'), got {arr.shape}"
                )
            setattr(self, key, arr)
        for key in _OBJECT_POSE:
            value = getattr(self, key)
            setattr(self, key, np.zeros((F, 3), np.float32) if value is None else _object_pose(value, key, F))
        if self.phase is not None:
            self.phase = _phase_codes(self.phase, F)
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

    @property
    def static(self) -> bool:
        """True when the object never moves: its pose (:attr:`object_rot`, :attr:`object_trans`) is
        the same on every frame (version-1 tracks: zeros, the world frame is the object frame)."""
        return bool(
            (self.object_rot == self.object_rot[:1]).all()
            and (self.object_trans == self.object_trans[:1]).all()
        )

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """Object-frame points ``[F, N, 3]`` (one set per frame) in the world frame, ``[F, N, 3]``
        float32: ``R(object_rot[f]) @ p + object_trans[f]``."""
        R, pts = self._object_rotations(points, "to_world")
        world = np.einsum("fij,fnj->fni", R, pts) + self.object_trans.astype(np.float64)[:, None]
        return world.astype(np.float32)

    def to_object(self, points: np.ndarray) -> np.ndarray:
        """World-frame points ``[F, N, 3]`` in the object frame, ``[F, N, 3]`` float64: the inverse
        of :meth:`to_world`, ``R(object_rot[f])ᵀ (p − object_trans[f])``."""
        R, pts = self._object_rotations(points, "to_object")
        return np.einsum("fji,fnj->fni", R, pts - self.object_trans.astype(np.float64)[:, None])

    def _object_rotations(self, points: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
        """(object rotations [F, 3, 3], points [F, N, 3]) in float64, the points' shape checked."""
        from gshoi.geometry import axis_angle_to_matrix

        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 3 or pts.shape[0] != len(self) or pts.shape[2] != 3:
            raise GshoiError(f"{what} needs points [{len(self)}, N, 3] (one set per frame), got {pts.shape}")
        return axis_angle_to_matrix(torch.from_numpy(self.object_rot.astype(np.float64))).numpy(), pts

    def world_keypoints(self) -> np.ndarray:
        """[F, 21, 3] keypoints in the world frame (the object-frame :attr:`keypoints` moved by the
        object's pose); equal to :attr:`keypoints` for a track whose object pose is zero."""
        return self.to_world(self.keypoints)

    def with_object_motion(self, source: PoseTrack) -> PoseTrack:
        """This hand with ``source``'s object pose and phases (same frame count): for the steps that
        rebuild a track from a new hand pose (the pose fit, GDP), which must keep them."""
        if len(source) != len(self):
            raise GshoiError(f"object motion of a {len(source)}-frame track given to a {len(self)}-frame one")
        return replace(
            self, object_rot=source.object_rot, object_trans=source.object_trans, phase=source.phase
        )

    def frames(self, which: str | int | slice) -> PoseTrack:
        """A sub-track: ``"all"``, ``"last"``, an index or a slice (object pose and phase follow)."""
        if which == "all":
            return self
        sel = slice(len(self) - 1, None) if which == "last" else which
        if isinstance(sel, int):
            sel = slice(sel, sel + 1 if sel != -1 else None)
        # Per-frame extras follow the frames; the rest (a text pose_source, per-track values) stay.
        extras = {k: v[sel] if np.ndim(v) and len(v) == len(self) else v for k, v in self.extras.items()}
        return replace(
            self,
            global_orient=self.global_orient[sel],
            finger_pose=self.finger_pose[sel],
            trans=self.trans[sel],
            keypoints=self.keypoints[sel],
            extras=extras,
            object_rot=self.object_rot[sel],
            object_trans=self.object_trans[sel],
            phase=None if self.phase is None else self.phase[sel],
        )

    @classmethod
    def from_pose(
        cls,
        hand,
        pose: torch.Tensor,
        trans: torch.Tensor,
        shape: torch.Tensor | None = None,
        *,
        object_rot: torch.Tensor | np.ndarray | None = None,
        object_trans: torch.Tensor | np.ndarray | None = None,
        phase: torch.Tensor | np.ndarray | None = None,
        **meta,
    ) -> PoseTrack:
        """Build a track from a hand model and pose [F, 16, 3], trans [F, 3], shape [S] (object
        frame); ``object_rot`` / ``object_trans`` [F, 3]: the object's pose (default: at rest at
        the origin), ``phase`` [F]: indices into :data:`PHASES` (-1 unknown)."""

        def np_(x):
            return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x

        meta.update(object_rot=np_(object_rot), object_trans=np_(object_trans), phase=np_(phase))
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
        arrays = {k: getattr(self, k) for k in (*_ARRAYS, "shape", *_OBJECT_POSE)}
        if self.phase is not None:
            arrays["phase"] = self.phase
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
    def load(cls, path: str | Path, *, max_frames: int | None = None) -> PoseTrack:
        """Read a track written by :meth:`save` (format version 1 or 2; a version-1 track, or a
        version-2 one without ``object_rot`` / ``object_trans``, has its object at rest at the
        origin, and ``phase`` None when absent).

        Every field is checked before use: numeric arrays of the documented shapes, finite and
        within ±:data:`MAX_ABS`; ``phase`` integer codes in -1..len(:data:`PHASES`)-1 (a
        version-1 file holding a version-2 field is refused); text fields are 0-d strings,
        ``fps`` a number in (0,
        :data:`MAX_FPS`]; a track longer than ``max_frames`` (default: the ``max_track_frames``
        cap of :mod:`gshoi.limits`) is refused. Known ``extra_*`` arrays (tracker recordings) are
        checked too (:data:`EXTRAS`). Errors are :class:`FileFormatError` naming the file and field.
        """
        from gshoi.limits import cap

        path = Path(path)
        data = load_npz(path, "pose track")
        missing = [k for k in (*_ARRAYS, "shape") if k not in data]
        if missing:
            raise FileFormatError(f"{path}: pose track lacks {missing}; expected keys {[*_ARRAYS, 'shape']}")
        version = _scalar(data, "format_version", path, "integer", FORMAT_VERSION)
        if not 1 <= version <= FORMAT_VERSION:
            newer = " is newer than this gshoi" if version > FORMAT_VERSION else " is not a valid version"
            raise FileFormatError(
                f"{path}: pose track field 'format_version' = {version}{newer} "
                f"(this gshoi reads {FORMAT_VERSION})"
            )
        for k in (*_ARRAYS, "shape"):
            _check_numbers(data[k], k, path)
        go = data["global_orient"]
        frames = len(go) if go.ndim else 0
        limit = int(cap("max_track_frames", max_frames))
        if frames > limit:
            raise FileFormatError(
                f"{path}: pose track field 'global_orient' has {frames} frames, more than the limit "
                f"of {limit} "
                "(max_track_frames: set GSHOI_MAX_TRACK_FRAMES or pass max_frames to allow longer tracks)"
            )
        if go.ndim != 2 or go.shape[1] != 3 or frames == 0:
            raise FileFormatError(
                f"{path}: pose track field 'global_orient' must be [F, 3] with F ≥ 1, got {go.shape}"
            )
        if data["shape"].ndim > 1:
            raise FileFormatError(
                f"{path}: pose track field 'shape' must be 1-D [S], got {data['shape'].shape}"
            )
        v2 = [k for k in (*_OBJECT_POSE, "phase") if k in data]
        if version < 2 and v2:
            raise FileFormatError(
                f"{path}: pose track declares format_version {version} but holds the version-2 field(s) "
                f"{v2}; set format_version to 2 (or drop them)"
            )
        for k in _OBJECT_POSE:
            if k in data:
                _check_numbers(data[k], k, path)
        if "phase" in data and data["phase"].dtype.kind not in "iu":
            raise FileFormatError(
                f"{path}: pose track field 'phase' must hold integer phase codes, "
                f"got dtype {data['phase'].dtype}"
            )
        try:
            track = cls(
                **{k: data[k] for k in (*_ARRAYS, "shape")},
                **{k: data[k] for k in v2},
                hand_model=_scalar(data, "hand_model", path, "text", "openhand"),
                object_id=_scalar(data, "object_id", path, "text", ""),
                fps=_scalar(data, "fps", path, "number", 30.0),
                side=_scalar(data, "side", path, "text", "right"),
            )
        except FileFormatError as exc:
            raise FileFormatError(f"{path}: {exc}") from exc
        for k, v in data.items():
            if k.startswith("extra_"):
                track.extras[k[6:]] = _check_extra(v, k, frames, path)
        return track


#: Known ``extra_*`` arrays (tracker recordings, tracker noise): per-frame trailing shape and
#: what their values may be: "nan" (finite, or NaN/Inf for frames without data), "finite",
#: "unit" (finite in [0, 1]) or "bool". Other extras are kept as they are (numbers or text).
EXTRAS: dict[str, tuple[tuple[int, ...], str]] = {
    "tracker_keypoints": ((21, 3), "nan"),
    "observed_keypoints": ((21, 3), "nan"),
    "fitted_keypoints": ((21, 3), "nan"),
    "confidence": ((21,), "unit"),
    "timestamps": ((), "finite"),
    "fit_error_m": ((), "nan"),
    "dropped": ((), "bool"),
}
_TEXT_EXTRAS = ("pose_source",)


def _object_pose(value, key: str, frames: int) -> np.ndarray:
    """``object_rot`` / ``object_trans``: [F, 3] finite float32 within ±MAX_ABS."""
    a = np.asarray(value)
    if a.dtype.kind not in "iuf":
        raise FileFormatError(f"pose track field {key!r} must hold numbers, got dtype {a.dtype}")
    if a.shape != (frames, 3):
        raise FileFormatError(
            f"pose track field {key!r} must be [{frames}, 3] ({frames} frames, as 'global_orient'), "
            f"got {a.shape}"
        )
    a = a.astype(np.float64)
    if not np.isfinite(a).all():
        f = int(np.flatnonzero(~np.isfinite(a).all(1))[0])
        raise FileFormatError(f"pose track field {key!r} contains NaN or Inf (frame {f})")
    if (np.abs(a) > MAX_ABS).any():
        raise FileFormatError(
            f"pose track field {key!r} holds values beyond ±{MAX_ABS:g} (metres/radians), "
            f"e.g. {np.abs(a).max():g}"
        )
    return a.astype(np.float32)


def _phase_codes(value, frames: int) -> np.ndarray:
    """``phase``: [F] integer codes in -1..len(PHASES)-1, returned as int8."""
    a = np.asarray(value)
    codes = f"-1 (unknown) or 0..{len(PHASES) - 1} ({', '.join(PHASES)})"
    if a.dtype.kind == "f" and np.isfinite(a).all() and (a == np.round(a)).all():
        a = a.astype(np.int64)  # whole numbers given as floats are fine in memory
    if a.dtype.kind not in "iu":
        raise FileFormatError(
            f"pose track field 'phase' must hold integer phase codes {codes}, got dtype {a.dtype}"
        )
    if a.shape != (frames,):
        raise FileFormatError(
            f"pose track field 'phase' must be [{frames}] ({frames} frames, as 'global_orient'), "
            f"got {a.shape}"
        )
    bad = (a < -1) | (a >= len(PHASES))
    if bad.any():
        f = int(np.flatnonzero(bad)[0])
        raise FileFormatError(
            f"pose track field 'phase' holds code {int(a[f])} at frame {f}; codes are {codes}"
        )
    return a.astype(np.int8)


def _check_numbers(a: np.ndarray, key: str, path: Path, *, nonfinite_ok: bool = False) -> None:
    if a.dtype.kind not in "iuf":
        raise FileFormatError(f"{path}: pose track field {key!r} must hold numbers, got dtype {a.dtype}")
    if a.dtype.kind != "f" or not a.size:
        bad = np.abs(a.astype(np.float64)) > MAX_ABS if a.size else np.zeros(0, bool)
    else:
        with np.errstate(invalid="ignore"):
            finite = np.isfinite(a)
            if not nonfinite_ok and not finite.all():
                raise FileFormatError(f"{path}: field {key!r} contains NaN or Inf")
            # (float16 holds nothing beyond the bound, and comparing would overflow the bound)
            big = float(np.finfo(a.dtype).max) > MAX_ABS
            bad = finite & (np.abs(a) > MAX_ABS) if big else np.zeros_like(finite)
    if bad.any():
        raise FileFormatError(
            f"{path}: pose track field {key!r} holds values beyond ±{MAX_ABS:g} (metres/radians), e.g. "
            f"{float(a.reshape(-1)[np.flatnonzero(bad.reshape(-1))[0]]):g}"
        )


def _check_extra(v: np.ndarray, key: str, frames: int, path: Path) -> np.ndarray:
    name = key[6:]
    if name in _TEXT_EXTRAS and v.dtype.kind not in "US":
        raise FileFormatError(f"{path}: pose track field {key!r} must be text, got dtype {v.dtype}")
    if name not in EXTRAS:
        if v.dtype.kind not in "biufUS":
            raise FileFormatError(f"{path}: pose track field {key!r} has unsupported dtype {v.dtype}")
        return v
    tail, kind = EXTRAS[name]
    if v.shape != (frames, *tail):
        dims = ", ".join(map(str, (frames, *tail)))
        raise FileFormatError(f"{path}: pose track field {key!r} must be [{dims}], got {v.shape}")
    if kind == "bool":
        if v.dtype.kind != "b":
            raise FileFormatError(f"{path}: pose track field {key!r} must be boolean, got dtype {v.dtype}")
        return v
    _check_numbers(v, key, path, nonfinite_ok=kind == "nan")
    if kind == "unit" and v.size and not ((v >= 0) & (v <= 1)).all():
        raise FileFormatError(f"{path}: pose track field {key!r} must lie in [0, 1]")
    return v


def _scalar(data: dict[str, np.ndarray], key: str, path: Path, kind: str, default):
    """A 0-d field: "integer", "number" (finite float; fps) or "text"; ``default`` when absent."""
    if key not in data:
        return default
    a = data[key]
    ok = {"integer": "iu", "number": "iuf", "text": "US"}[kind]
    if a.ndim != 0 or a.dtype.kind not in ok:
        raise FileFormatError(
            f"{path}: pose track field {key!r} must be a single {kind} value, got an array of dtype "
            f"{a.dtype} and shape {a.shape}"
        )
    if kind == "text":
        v = a.item()
        return v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)
    if kind == "integer":
        return int(a)
    v = float(a)
    if not (np.isfinite(v) and 0 < v <= MAX_FPS):
        raise FileFormatError(
            f"{path}: pose track field {key!r} = {v} must be a frame rate in (0, {MAX_FPS:g}] Hz"
        )
    return v
