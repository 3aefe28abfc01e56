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

import json
import logging
import struct
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gshoi.data.track import PoseTrack
from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.hand.safe_pickle import safe_load_pickle, safe_loads_pickle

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
def _npy_member(data: bytes, source: str) -> Any:
    """One .npy payload: numeric arrays by numpy (no pickle), object arrays by the safe unpickler."""
    import io

    if data[:6] != b"\x93NUMPY":
        raise FileFormatError(f"{source}: not a .npy array")
    major = data[6]
    if major == 1:
        (hlen,) = struct.unpack("<H", data[8:10])
        start = 10 + hlen
    else:
        (hlen,) = struct.unpack("<I", data[8:12])
        start = 12 + hlen
    header = data[:start].decode("latin1")
    if "'O'" not in header and "|O" not in header:
        return np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
    obj = safe_loads_pickle(data[start:], source)
    if isinstance(obj, np.ndarray) and obj.dtype == object and obj.ndim == 0:
        return obj.item()
    return obj


def read_params(path: str | Path) -> dict[str, Any]:
    """The raw (possibly nested) mapping of a .npz / .npy / .pkl / .json file, without plain pickle."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"MANO sequence {path} does not exist")
    ext = path.suffix.lower()
    try:
        if ext == ".npz":
            with zipfile.ZipFile(path) as z:
                out = {
                    n[:-4]: _npy_member(z.read(n), f"{path}[{n[:-4]}]")
                    for n in z.namelist()
                    if n.endswith(".npy")
                }
        elif ext == ".npy":
            out = _npy_member(path.read_bytes(), str(path))
        elif ext in (".pkl", ".pickle"):
            out = safe_load_pickle(path)
        elif ext == ".json":
            out = json.loads(path.read_text())
        else:
            raise FileFormatError(f"{path}: unsupported extension {ext!r}; use .npz, .npy, .pkl or .json")
    except GshoiError:
        raise
    except Exception as exc:
        raise FileFormatError(f"{path}: cannot read ({type(exc).__name__}: {exc})") from exc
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
    try:
        a = np.asarray(value.detach().cpu().numpy() if hasattr(value, "detach") else value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FileFormatError(f"{source}: {what} is not a numeric array ({exc})") from exc
    if not np.isfinite(a).all():
        raise FileFormatError(f"{source}: {what} contains NaN or Inf")
    return a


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
    pose = pose.reshape(pose.shape[0], -1) if pose.ndim >= 2 else pose.reshape(1, -1)
    F, width = pose.shape
    k_go, go = _get(data, "global_orient", keys, source)
    if width == 48 and pca_components is None:
        go = pose[:, :3] if go is None else _arr(go, repr(k_go), source).reshape(F, 3)
        pose, width = pose[:, 3:], 45
    elif go is None:
        raise FileFormatError(f"{source}: no global orientation; expected one of {ALIASES['global_orient']}")
    else:
        go = _arr(go, repr(k_go), source)
        if go.size != 3 * F:
            raise FileFormatError(f"{source}: {k_go!r} must be [{F}, 3] to match {k_pose!r}, got {go.shape}")
        go = go.reshape(F, 3)
    if flat_hand_mean is None:
        _, flag = _get(data, "flat_hand_mean", keys, source)
        flat_hand_mean = True if flag is None else bool(np.asarray(flag).item())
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
        raise FileFormatError(f"{source}: {k_tr!r} must be [{F}, 3], got {trans.shape}")
    k_b, betas = _get(data, "betas", keys, source)
    betas = np.zeros(hand.shape_dim) if betas is None else _arr(betas, repr(k_b), source)
    if betas.ndim == 2:
        if betas.shape[0] not in (1, F):
            raise FileFormatError(f"{source}: {k_b!r} must be [10] or [{F}, 10], got {betas.shape}")
        if np.ptp(betas, axis=0).max() > 1e-6:
            log.warning("%s: per-frame betas vary; using their mean", source)
        betas = betas.mean(0)
    betas = betas.reshape(-1)
    if betas.size > hand.shape_dim:
        log.warning("%s: %d betas given, the model uses the first %d", source, betas.size, hand.shape_dim)
    betas = np.pad(betas[: hand.shape_dim], (0, max(0, hand.shape_dim - betas.size)))
    if fps is None:
        _, f = _get(data, "fps", keys, source)
        fps = 30.0 if f is None else float(np.asarray(f).item())
    full = np.concatenate([go[:, None], pose.reshape(F, 15, 3)], 1)  # flat-relative [F, 16, 3]
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
    model_pose = full.copy()
    if not hand.flat_hand_mean:  # the model adds hands_mean itself
        model_pose[:, 1:] -= comps[1].numpy().reshape(15, 3)
    with torch.no_grad():
        kp = hand.forward(t(model_pose), t(trans.reshape(F, 3)), t(betas)).keypoints.numpy()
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
