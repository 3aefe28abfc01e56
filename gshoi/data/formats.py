"""External MANO-parameter sequences (GeneOH / TOCH / GRAB style) → :class:`PoseTrack`.

Files: ``.npz`` / ``.npy`` (object arrays, as GRAB writes them, are decoded by the
restricted unpickler, never plain pickle), ``.pkl`` (restricted unpickler,
:mod:`gshoi.hand.safe_pickle`), ``.json``. The accepted keys are in :data:`ALIASES` and
docs/formats.md; a GRAB-style file nests them under ``rhand`` / ``lhand`` (and
``params``). The hand pose is 45-D axis-angle (15 joints), 48-D (with the global
orientation first) or PCA coefficients (any n ≤ 45, usually 24) decoded with the MANO
model's ``hands_components``; ``flat_hand_mean`` says whether the file's pose is relative
to the flat template (True) or to MANO's mean hand (False, ``hands_mean`` is added).

The returned track stores the pose relative to the flat template, so it is reproduced by
``ManoHand(path, flat_hand_mean=True)``; its ``hand_model`` is ``"mano:<model path>"``.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gshoi.config import short_repr
from gshoi.data.track import MAX_ABS, MAX_FPS, PoseTrack
from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.hand.safe_pickle import safe_load_pickle, safe_loads_pickle
from gshoi.io import load_npy, load_npz, read_json

__all__ = ["ALIASES", "load_mano_sequence", "mano_params_to_track", "read_params"]

log = logging.getLogger(__name__)

#: Field → accepted key names, first match wins.
ALIASES: dict[str, tuple[str, ...]] = {
    "global_orient": ("global_orient", "root_orient", "rot", "global_rot", "root_pose"),
    "hand_pose": ("hand_pose", "fullpose", "full_pose", "pose", "poses", "theta", "hand_theta", "mano_pose"),
    "trans": ("transl", "trans", "translation", "mano_trans"),
    "betas": ("betas", "beta", "shape", "mano_betas"),
    "fps": ("fps", "framerate", "frame_rate", "mocap_framerate"),
    "flat_hand_mean": ("flat_hand_mean",),
}
_NESTS = {"right": ("rhand", "right_hand", "right"), "left": ("lhand", "left_hand", "left")}


# ---------------------------------------------------------------------------------------- reading
def _objects(payload: bytes, where: str) -> Any:
    """An object array's pickle (GRAB's nested dicts) through the restricted unpickler; 0-d → its item."""
    obj = safe_loads_pickle(payload, where)
    if isinstance(obj, np.ndarray) and obj.dtype == object and obj.ndim == 0:
        return obj.item()
    return obj


def read_params(path: str | Path) -> dict[str, Any]:
    """The raw (possibly nested) mapping of a .npz / .npy / .pkl / .json file, without plain pickle.

    .npz members and .npy files are checked before they are read (:func:`gshoi.io.load_npz`:
    headers against sizes, zip bombs); object arrays go through the restricted unpickler.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"MANO sequence {path} does not exist")
    ext = path.suffix.lower()
    try:
        if ext == ".npz":
            out = load_npz(path, "MANO sequence", objects=_objects)
        elif ext == ".npy":
            out = load_npy(path, "MANO sequence", objects=_objects)
        elif ext in (".pkl", ".pickle"):
            out = safe_load_pickle(path)
        elif ext == ".json":
            out = read_json(path)
        else:
            raise FileFormatError(f"{path}: unsupported extension {ext!r}; use .npz, .npy, .pkl or .json")
    except GshoiError:
        raise
    except Exception as exc:
        raise FileFormatError(f"{path}: cannot read ({type(exc).__name__}: {str(exc)[:200]})") from exc
    if not isinstance(out, Mapping):
        raise FileFormatError(f"{path}: expected a mapping of MANO parameters, got {type(out).__name__}")
    return dict(out)


# ---------------------------------------------------------------------------------------- mapping
def _unnest(data: Mapping, side: str | None, source: str) -> tuple[Mapping, str | None]:
    """GRAB-style ``{"rhand": {"params": {...}}}`` → the inner mapping and the side it names."""
    found = {s: k for s, keys in _NESTS.items() for k in keys if isinstance(data.get(k), Mapping)}
    if found:
        if side is None:
            if len(found) > 1:
                raise GshoiError(
                    f"{source}: holds both hands ({sorted(found.values())}); pass side='right'|'left'"
                )
            side = next(iter(found))
        if side not in found:
            raise GshoiError(f"{source}: no {side} hand (found {sorted(found.values())})")
        data = data[found[side]]
    if isinstance(data.get("params"), Mapping):
        data = data["params"]
    return data, side


def _get(data: Mapping, field: str, keys: Mapping[str, str] | None, source: str):
    names = (keys[field],) if keys and field in keys else ALIASES[field]
    for k in names:
        if k in data and data[k] is not None:
            return k, data[k]
    return None, None


def _arr(value, what: str, source: str) -> np.ndarray:
    if isinstance(value, np.ndarray) and value.dtype.kind not in "biuf":
        raise FileFormatError(f"{source}: {what} is not a numeric array (dtype {value.dtype})")
    if isinstance(value, str | bytes | Mapping):
        raise FileFormatError(f"{source}: {what} is not a numeric array ({type(value).__name__})")
    try:
        with np.errstate(all="ignore"):
            a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise FileFormatError(f"{source}: {what} is not a numeric array ({str(exc)[:120]})") from exc
    if not np.isfinite(a).all():
        raise FileFormatError(f"{source}: {what} contains NaN or Inf")
    if a.size and np.abs(a).max() > MAX_ABS:
        raise FileFormatError(f"{source}: {what} holds values beyond ±{MAX_ABS:g} (metres/radians)")
    return a


def _scalar(value, what: str, source: str, kind: str):
    """A 0-d or one-element value: "fps" (a frame rate in (0, MAX_FPS]) or "flag" (bool or 0/1)."""
    a = np.asarray(value) if not isinstance(value, str | bytes | Mapping | list) else None
    if a is None or a.size != 1 or a.dtype.kind not in ("b" if kind == "flag" else "") + "iuf":
        must = "true/false" if kind == "flag" else "number"
        raise FileFormatError(f"{source}: {what} must be a single {must}, got {short_repr(value)}")
    v = a.reshape(-1)[0].item()
    if kind == "flag":
        if v not in (0, 1):
            raise FileFormatError(f"{source}: {what} must be true or false, got {short_repr(v)}")
        return bool(v)
    if not (np.isfinite(v) and 0 < v <= MAX_FPS):
        raise FileFormatError(f"{source}: {what} = {v} must be a frame rate in (0, {MAX_FPS:g}] Hz")
    return float(v)


def mano_params_to_track(
    data: Mapping[str, Any],
    hand,
    *,
    side: str | None = None,
    pca_components: int | None = None,
    flat_hand_mean: bool | None = None,
    fps: float | None = None,
    object_id: str = "",
    keys: Mapping[str, str] | None = None,
    source: str = "<params>",
) -> PoseTrack:
    """A PoseTrack from a mapping of MANO parameters (module docstring for the layout).

    hand: a :class:`~gshoi.hand.mano.ManoHand` (needed for PCA decoding and keypoints).
    pca_components: the number of PCA coefficients expected (None: inferred from the width;
        a width of 45 is axis-angle unless pca_components=45).
    flat_hand_mean: the file's pose convention; None reads a ``flat_hand_mean`` entry, else True.
    keys: overrides of :data:`ALIASES`, e.g. ``{"hand_pose": "rhand_pose"}``.
    """
    if not hasattr(hand, "pca_components") or getattr(hand, "name", "") != "mano":
        raise GshoiError("MANO sequences need a ManoHand model (gshoi.hand.mano.ManoHand) to decode them")
    data, side = _unnest(data, side, source)
    if side is not None and side != hand.side:
        raise GshoiError(f"{source}: the sequence is a {side} hand but the MANO model is {hand.side}")
    k_pose, pose = _get(data, "hand_pose", keys, source)
    if pose is None:
        raise FileFormatError(
            f"{source}: no hand pose; expected one of {ALIASES['hand_pose']} (found {sorted(data)})"
        )
    pose = _arr(pose, repr(k_pose), source)
    if pose.ndim > 2 or not pose.size or (pose.ndim == 2 and not pose.shape[1]):
        raise FileFormatError(f"{source}: {k_pose!r} must be [F, 45], [F, 48] or [F, n], got {pose.shape}")
    pose = pose.reshape(pose.shape[0], -1) if pose.ndim == 2 else pose.reshape(1, -1)
    F, width = pose.shape
    from gshoi.limits import cap

    if F > cap("max_track_frames"):
        raise FileFormatError(
            f"{source}: {k_pose!r} has {F} frames, more than the limit of {int(cap('max_track_frames'))} "
            "(set GSHOI_MAX_TRACK_FRAMES to allow longer sequences)"
        )
    k_go, go = _get(data, "global_orient", keys, source)
    if width == 48 and pca_components is None:
        if go is not None:
            go = _arr(go, repr(k_go), source)
            if go.size != 3 * F:
                raise FileFormatError(
                    f"{source}: {k_go!r} must be [{F}, 3] to match {k_pose!r}, got {go.shape}"
                )
        go = pose[:, :3] if go is None else go.reshape(F, 3)
        pose, width = pose[:, 3:], 45
    elif go is None:
        raise FileFormatError(
            f"{source}: {k_pose!r} has {width} values a frame and there is no global orientation; expected "
            f"one of {ALIASES['global_orient']}, or 48 values a frame (global orientation first)"
        )
    else:
        go = _arr(go, repr(k_go), source)
        if go.size != 3 * F:
            raise FileFormatError(f"{source}: {k_go!r} must be [{F}, 3] to match {k_pose!r}, got {go.shape}")
        go = go.reshape(F, 3)
    if flat_hand_mean is None:
        k_flag, flag = _get(data, "flat_hand_mean", keys, source)
        flat_hand_mean = True if flag is None else _scalar(flag, repr(k_flag), source, "flag")
    comps = hand.pca_components()
    if pca_components is not None or width != 45:
        n = width if pca_components is None else int(pca_components)
        if n != width or not 1 <= n <= 45:
            raise FileFormatError(
                f"{source}: {k_pose!r} has {width} values a frame; expected {n} PCA coefficients"
            )
        if comps is None:
            raise GshoiError(
                f"{source}: PCA pose coefficients need the MANO model's hands_components, which it lacks"
            )
        pose = pose @ comps[0][:n].numpy()
    if not flat_hand_mean:
        if comps is None:
            raise GshoiError(
                f"{source}: flat_hand_mean=False needs the MANO model's hands_mean, which it lacks"
            )
        pose = pose + comps[1].numpy()
    k_tr, trans = _get(data, "trans", keys, source)
    if trans is None:
        raise FileFormatError(f"{source}: no translation; expected one of {ALIASES['trans']}")
    trans = _arr(trans, repr(k_tr), source)
    if trans.size != 3 * F:
        raise FileFormatError(f"{source}: {k_tr!r} must be [{F}, 3] to match {k_pose!r}, got {trans.shape}")
    k_b, betas = _get(data, "betas", keys, source)
    betas = np.zeros(hand.shape_dim) if betas is None else _arr(betas, repr(k_b), source)
    if betas.ndim > 2 or (betas.ndim == 2 and betas.shape[0] == 0):
        raise FileFormatError(f"{source}: {k_b!r} must be [10] or [{F}, 10], got {betas.shape}")
    if betas.ndim == 2:
        if betas.shape[0] not in (1, F):
            raise FileFormatError(
                f"{source}: {k_b!r} must be [10] or [{F}, 10] to match {k_pose!r}, got {betas.shape}"
            )
        if np.ptp(betas, axis=0).max() > 1e-6:
            log.warning("%s: per-frame betas vary; using their mean", source)
        betas = betas.mean(0)
    betas = betas.reshape(-1)
    if betas.size > hand.shape_dim:
        log.warning("%s: %d betas given, the model uses the first %d", source, betas.size, hand.shape_dim)
    betas = np.pad(betas[: hand.shape_dim], (0, max(0, hand.shape_dim - betas.size)))
    if fps is None:
        k_fps, f = _get(data, "fps", keys, source)
        fps = 30.0 if f is None else _scalar(f, repr(k_fps), source, "fps")
    full = np.concatenate([go[:, None], pose.reshape(F, 15, 3)], 1)  # flat-relative [F, 16, 3]
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    model_pose = full.copy()
    if not hand.flat_hand_mean:  # the model adds hands_mean itself
        model_pose[:, 1:] -= comps[1].numpy().reshape(15, 3)
    kp = np.empty((F, 21, 3))
    step = 256  # forward kinematics in chunks: its temporaries are ~100 kB a frame
    with torch.no_grad():
        for i in range(0, F, step):
            j = min(F, i + step)
            kp[i:j] = hand.forward(
                t(model_pose[i:j]), t(trans.reshape(F, 3)[i:j]), t(betas)
            ).keypoints.numpy()
    if not np.isfinite(kp).all() or np.abs(kp).max() > MAX_ABS:
        raise FileFormatError(f"{source}: the MANO forward pass of this sequence gives non-finite keypoints")
    return PoseTrack(
        full[:, 0],
        full[:, 1:],
        trans.reshape(F, 3),
        betas,
        kp,
        hand_model=f"mano:{getattr(hand, 'source', '')}",
        object_id=object_id,
        fps=float(fps),
        side=hand.side,
    )


def load_mano_sequence(
    path: str | Path,
    hand,
    *,
    side: str | None = None,
    pca_components: int | None = None,
    flat_hand_mean: bool | None = None,
    fps: float | None = None,
    object_id: str = "",
    keys: Mapping[str, str] | None = None,
) -> PoseTrack:
    """Read a GeneOH/TOCH/GRAB-style MANO sequence file into a PoseTrack.

    hand: a ManoHand or the path of the user's MANO ``.pkl`` (loaded for ``side``, default
    right). Other arguments as in :func:`mano_params_to_track`.
    """
    if isinstance(hand, str | Path):
        from gshoi.hand.mano import ManoHand

        hand = ManoHand(hand, side=side)
    return mano_params_to_track(
        read_params(path),
        hand,
        side=side,
        pca_components=pca_components,
        flat_hand_mean=flat_hand_mean,
        fps=fps,
        object_id=object_id,
        keys=keys,
        source=str(path),
    )
