"""ManoHand: the :class:`~gshoi.hand.base.HandModel` interface over the user's MANO file.

MANO (Romero et al. 2017) is licensed and never shipped: the user points gshoi at their own
``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``, which is read by :func:`safe_load_pickle` (no
chumpy, no code execution).

Model (all torch, batched, differentiable; device and dtype follow ``pose``)::

    v_shaped = v_template + shapedirs · betas
    J        = J_regressor · v_shaped                      # 16 rest joints
    v_posed  = v_shaped + posedirs · vec(R_k − I, k = 1…15)  # pose blend shapes
    G_k      = G_parent(k) · [R_k | J_k − J_parent(k)]       # G_0 = [R_0 | J_0]
    vertices = Σ_k w_vk · G_k · [I | −J_k] · v_posed + trans

The pose is 16 axis-angle rotations relative to the flat template (``flat_hand_mean=True``,
the default). With ``flat_hand_mean=False`` the pose is relative to MANO's mean (relaxed)
hand: ``hands_mean`` is added to the 15 finger rotations before everything else, as the
original MANO code does.

Bone-local frames. MANO's joint rotations are expressed in world-aligned rest frames.
gshoi's Euler angles (twist x, abduction y, flexion z) need bone frames, so each joint k
gets a rest frame A_k (columns x, y, z) built from the rest skeleton of the template:

* x: along the bone, towards the next joint of the finger (the fingertip vertex for the
  last joint); for the wrist, towards the middle-finger MCP;
* y: the palm normal (pointing out of the palm), orthogonalised against x; for the thumb
  the normal is first rolled by ``anatomy.THUMB_PAD_ROLL_DEG`` towards the fingers, as in
  the built-in hand, because the thumb pad faces the index finger;
* z = x × y: positive rotation about z bends the bone towards the palm (flexion).

The palm normal is the normal of the plane through the wrist, index MCP and pinky MCP. Its
sign is fixed by the side: for a right hand x × y points from the pinky to the index (the
thumb side, +z of gshoi's canonical right hand), for a left hand the other way, so a left
hand's frames are the mirror images of the right's and :func:`topology.mirror_limits`
applies. The frames come from the template, not the shaped hand, so Euler angles do not
depend on ``betas``.

Side. The constructor's ``side`` wins; otherwise a ``'side'`` entry in the data; otherwise
the geometry (the mean pose ``hands_mean`` curls the fingers towards the palm, which gives
the palm side, and the thumb is on the x × palm side of a right hand); otherwise the file
name (``LEFT`` / ``RIGHT``).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from math import cos, radians, sin
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gshoi import geometry as geo
from gshoi.errors import FileFormatError, GshoiError, ShapeError
from gshoi.hand import anatomy
from gshoi.hand.base import HandOutput, as_batch, euler_to_local, lbs, local_to_euler
from gshoi.hand.safe_pickle import safe_load_pickle, to_array
from gshoi.hand.topology import (
    FINGER_JOINTS,
    FINGERS,
    KEYPOINTS_FROM_MANO21,
    MANO_PARENTS,
    MANO_TIP_VERTEX_IDS,
    NUM_JOINTS,
    joint_limits,
    mirror_limits,
)

log = logging.getLogger(__name__)

__all__ = ["ManoHand"]

NUM_VERTICES = 778
NUM_FACES = 1538
NUM_BETAS = 10
_REQUIRED: dict[str, tuple[int, ...]] = {
    "v_template": (NUM_VERTICES, 3),
    "shapedirs": (NUM_VERTICES, 3, NUM_BETAS),
    "posedirs": (NUM_VERTICES, 3, 9 * (NUM_JOINTS - 1)),
    "J_regressor": (NUM_JOINTS, NUM_VERTICES),
    "weights": (NUM_VERTICES, NUM_JOINTS),
    "kintree_table": (2, NUM_JOINTS),
    "f": (NUM_FACES, 3),
}
_OPTIONAL: dict[str, tuple[int, ...]] = {"hands_components": (45, 45), "hands_mean": (45,)}
#: MANO joint whose bone ends at each fingertip vertex (tips in thumb…pinky order).
_TIP_JOINT = {FINGER_JOINTS[f][2]: MANO_TIP_VERTEX_IDS[i] for i, f in enumerate(FINGERS)}


def _field(data: Mapping[str, Any], key: str, shape: tuple[int, ...], source: str) -> np.ndarray:
    if key not in data:
        raise FileFormatError(
            f"{source}: the MANO model has no '{key}' (expected shape {shape}); "
            f"found keys {sorted(map(str, data))}"
        )
    arr = to_array(data[key], f"'{key}'", source, shape)
    if arr.shape != shape:
        raise FileFormatError(
            f"{source}: '{key}' has shape {arr.shape}, expected {shape} (not a MANO hand model?)"
        )
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise FileFormatError(f"{source}: '{key}' contains NaN or infinite values")
    return arr


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _frame(x: np.ndarray, y_hint: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Columns (x, y, z): x given, y = y_hint made ⟂ x (fallback hint if parallel), z = x × y."""
    x = _unit(x)
    y = y_hint - (y_hint @ x) * x
    if np.linalg.norm(y) < 1e-6:
        y = fallback - (fallback @ x) * x
    y = _unit(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def _palm_normal(J: np.ndarray, side: str) -> np.ndarray:
    """Unit normal of the plane wrist / index MCP / pinky MCP, signed by ``side`` (module doc)."""
    x = J[4] - J[0]
    n = _unit(np.cross(J[1] - J[0], J[7] - J[0]))
    thumb_side = np.cross(x, n) @ (J[1] - J[7]) > 0
    if thumb_side != (side == "right"):
        n = -n
    return n


def rest_frames(J: np.ndarray, tips: dict[int, np.ndarray], side: str) -> np.ndarray:
    """Rest bone frames A: [16, 3, 3] from rest joints J: [16, 3] and tip points {joint: [3]}."""
    n = _palm_normal(J, side)
    A = np.zeros((NUM_JOINTS, 3, 3))
    A[0] = _frame(J[4] - J[0], n, J[1] - J[7])
    roll = radians(anatomy.THUMB_PAD_ROLL_DEG)
    thumb = set(FINGER_JOINTS["thumb"])
    for finger in FINGERS:
        ids = FINGER_JOINTS[finger]
        for i, k in enumerate(ids):
            child = tips[k] if i == 2 else J[ids[i + 1]]
            x = _unit(child - J[k])
            hint = n
            if k in thumb:
                towards_fingers = np.cross(n, x)
                if towards_fingers @ (J[1] - J[7]) > 0:
                    towards_fingers = -towards_fingers
                hint = cos(roll) * n + sin(roll) * _unit(towards_fingers)
            A[k] = _frame(x, hint, A[0][:, 2])
    return A


class ManoHand:
    """MANO hand model from the user's own ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``.

    model: path to the pickle, or an already-loaded mapping (see :meth:`from_dict`).
    side: "right" / "left", or None to read it from the model (see the module docstring).
    flat_hand_mean: True (default) if poses are relative to the flat template; False if
        relative to MANO's mean hand (``hands_mean`` is then added to the finger rotations).
    """

    name = "mano"
    shape_dim = NUM_BETAS

    def __init__(
        self,
        model: str | os.PathLike | Mapping[str, Any],
        side: str | None = None,
        *,
        flat_hand_mean: bool = True,
    ) -> None:
        if isinstance(model, Mapping):
            data, self.source = model, "<dict>"
        else:
            self.source = os.fspath(model)
            data = safe_load_pickle(self.source)
            if not isinstance(data, Mapping):
                raise FileFormatError(
                    f"{self.source}: expected a dict of MANO arrays, got {type(data).__name__}"
                )
        src = self.source
        arr = {k: _field(data, k, shp, src) for k, shp in _REQUIRED.items()}
        opt = {k: _field(data, k, shp, src) if data.get(k) is not None else None
               for k, shp in _OPTIONAL.items()}  # fmt: skip
        self._v_template, self._shapedirs = arr["v_template"], arr["shapedirs"]
        self._posedirs, self._J_regressor = arr["posedirs"], arr["J_regressor"]
        self._weights, self._faces = arr["weights"], arr["f"].astype(np.int64)
        self._components, self._mean = opt["hands_components"], opt["hands_mean"]
        self._check_topology(arr["kintree_table"])
        self.flat_hand_mean = bool(flat_hand_mean)
        if not self.flat_hand_mean and self._mean is None:
            raise FileFormatError(f"{src}: flat_hand_mean=False needs 'hands_mean', which is absent")
        self._J_rest = self._J_regressor @ self._v_template  # [16, 3]
        # The side comes first (it may need a forward pass); frames are not used by it.
        self._A = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
        self._cache: dict[tuple[torch.device, torch.dtype], dict[str, Tensor]] = {}
        try:  # a degenerate rest skeleton (coincident joints, a flat palm) has no bone frames
            with np.errstate(divide="raise", invalid="raise", over="raise"):
                self.side = self._resolve_side(side, data)
                tips = {k: self._v_template[v] for k, v in _TIP_JOINT.items()}
                self._A = rest_frames(self._J_rest, tips, self.side)  # [16, 3, 3]
        except FloatingPointError as exc:
            raise FileFormatError(
                f"{src}: the rest skeleton given by 'J_regressor' and 'v_template' is degenerate "
                f"(coincident joints or a flat palm: {exc}); not a MANO hand model?"
            ) from exc
        if not np.isfinite(self._A).all():
            raise FileFormatError(
                f"{src}: the rest skeleton given by 'J_regressor' and 'v_template' is not finite"
            )
        self._cache = {}
        log.info("loaded %r", self)

    @classmethod
    def from_dict(
        cls, data: Mapping[str, Any], side: str | None = None, *, flat_hand_mean: bool = True
    ) -> ManoHand:
        """Build from an already-loaded mapping of MANO arrays (e.g. in tests or converters)."""
        if not isinstance(data, Mapping):
            raise FileFormatError(f"from_dict needs a mapping, got {type(data).__name__}")
        return cls(data, side, flat_hand_mean=flat_hand_mean)

    # ------------------------------------------------------------------ validation / side

    def _check_topology(self, kintree: np.ndarray) -> None:
        src = self.source
        ids = kintree[1].astype(np.int64)
        raw = kintree[0].astype(np.int64)
        parents = np.where((raw < 0) | (raw >= NUM_JOINTS), -1, raw)
        if sorted(ids.tolist()) != list(range(NUM_JOINTS)):
            raise FileFormatError(f"{src}: kintree_table row 1 must list joints 0…15, got {ids}")
        by_id = np.empty(NUM_JOINTS, dtype=np.int64)
        by_id[ids] = parents
        if tuple(by_id.tolist()) != MANO_PARENTS:
            raise FileFormatError(
                f"{src}: kintree_table parents {tuple(by_id.tolist())} differ from MANO's "
                f"{MANO_PARENTS}; gshoi's joint order assumes the MANO hand tree"
            )
        self._parents = tuple(int(p) for p in by_id)
        if self._faces.min() < 0 or self._faces.max() >= NUM_VERTICES:
            raise FileFormatError(f"{src}: 'f' has vertex indices outside 0…{NUM_VERTICES - 1}")
        sums = self._weights.sum(1)
        if np.abs(sums - 1).max() > 1e-3:
            log.warning("%s: skinning weights rows sum to %.4g…%.4g", src, sums.min(), sums.max())

    def _side_from_geometry(self) -> str | None:
        """Palm side from the mean pose's finger curl, then chirality from the thumb side."""
        if self._mean is None:
            return None
        J = self._J_rest
        n = _unit(np.cross(J[1] - J[0], J[7] - J[0]))  # unsigned palm-plane normal
        full = torch.zeros(1, NUM_JOINTS, 3, dtype=torch.float64)
        full[0, 1:] = torch.from_numpy(self._mean.reshape(15, 3))
        zeros = torch.zeros(1, NUM_BETAS, dtype=torch.float64)
        tips = [8, 12, 16, 20]  # index…pinky tips (MediaPipe order)
        with torch.no_grad():
            posed = self._posed(full, zeros[:, :3], zeros, self._buffers(full), False)
            moved = posed.keypoints[0, tips] - self.rest_keypoints(zeros)[0, tips]
        curl = moved.numpy() @ n
        if np.abs(curl).max() < 1e-3 or abs(np.sign(curl).sum()) < 3:
            return None
        palm = n if curl.mean() > 0 else -n
        return "right" if np.cross(J[4] - J[0], palm) @ (J[1] - J[7]) > 0 else "left"

    def _resolve_side(self, side: str | None, data: Mapping[str, Any]) -> str:
        guess = self._side_from_geometry()
        stem = Path(self.source).name.lower()
        from_name = "left" if "left" in stem else "right" if "right" in stem else None
        for candidate, origin in ((side, "argument"), (data.get("side"), "'side' entry")):
            if isinstance(candidate, bytes):
                candidate = candidate.decode("latin1")
            if candidate is not None:
                if candidate not in ("right", "left"):
                    raise GshoiError(f"side must be 'right' or 'left', got {candidate!r} ({origin})")
                if guess is not None and guess != candidate:
                    log.warning("%s: side=%s from the %s, the geometry says %s",
                                self.source, candidate, origin, guess)  # fmt: skip
                return str(candidate)
        if guess is not None:
            return guess
        if from_name is not None:
            return from_name
        raise GshoiError(
            f"{self.source}: cannot tell whether this MANO model is a right or a left hand; "
            "pass side='right' or side='left'"
        )

    # ------------------------------------------------------------------ protocol

    @property
    def faces(self) -> np.ndarray:
        """[1538, 3] int64 triangle indices."""
        return self._faces

    @property
    def num_vertices(self) -> int:
        return NUM_VERTICES

    @property
    def limits(self) -> Tensor:
        """[15, 3, 2] (lo, hi) bone-local Euler limits (rad), mirrored for a left hand."""
        lim = joint_limits()
        if self.side == "left":
            lim = mirror_limits(lim)
        return torch.as_tensor(lim, dtype=torch.get_default_dtype())

    @property
    def rest_frames(self) -> Tensor:
        """[16, 3, 3] rest bone frames A_k (columns x bone, y palm, z flexion axis)."""
        return torch.as_tensor(self._A, dtype=torch.get_default_dtype())

    @property
    def skin_weights(self) -> Tensor:
        """[778, 16] linear-blend-skinning weights."""
        return torch.as_tensor(self._weights, dtype=torch.get_default_dtype())

    def pca_components(self) -> tuple[Tensor, Tensor] | None:
        """(hands_components [45, 45], hands_mean [45]) as float64 tensors, or None.

        Rows of ``hands_components`` are MANO's pose PCA basis of the 15 finger rotations
        (axis-angle, flattened); ``hands_mean`` is zeros if the file has no mean.
        """
        if self._components is None:
            return None
        mean = self._mean if self._mean is not None else np.zeros(45)
        return torch.from_numpy(self._components.astype(np.float64)), torch.from_numpy(
            mean.astype(np.float64)
        )

    def _buffers(self, ref: Tensor) -> dict[str, Tensor]:
        key = (ref.device, ref.dtype)
        if key not in self._cache:
            mean = np.zeros((NUM_JOINTS, 3))  # [16, 3]: hands_mean on the finger joints
            if self._mean is not None:
                mean[1:] = self._mean.reshape(-1, 3)
            arrays = {"v_template": self._v_template, "shapedirs": self._shapedirs,
                      "posedirs": self._posedirs, "J_regressor": self._J_regressor,
                      "weights": self._weights, "A": self._A, "mean": mean}  # fmt: skip
            self._cache[key] = {
                k: torch.as_tensor(np.asarray(v, dtype=np.float64)).to(ref.device, ref.dtype)
                for k, v in arrays.items()
            }
        return self._cache[key]

    def _full_pose(self, pose: Tensor, buf: dict[str, Tensor], flat: bool) -> Tensor:
        """pose: [..., 16, 3] → rotations relative to the flat template."""
        return pose if flat else pose + buf["mean"]

    def _rest(self, shape: Tensor, buf: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """shape: [B, 10] → shaped rest vertices [B, 778, 3] and joints [B, 16, 3]."""
        v_shaped = buf["v_template"] + torch.einsum("vck,bk->bvc", buf["shapedirs"], shape)
        return v_shaped, torch.einsum("jv,bvc->bjc", buf["J_regressor"], v_shaped)

    def forward(
        self,
        pose: Tensor,
        trans: Tensor | None = None,
        shape: Tensor | None = None,
        *,
        with_vertices: bool = False,
    ) -> HandOutput:
        """pose: [B, 16, 3] axis-angle; trans: [B, 3]; shape (betas): [B, 10] or [10]."""
        if not pose.is_floating_point():
            pose = pose.to(torch.get_default_dtype())
        pose, trans, shape = as_batch(pose, trans, shape, self.shape_dim)
        buf = self._buffers(pose)
        full = self._full_pose(pose, buf, self.flat_hand_mean)
        return self._posed(full, trans, shape, buf, with_vertices)

    def _posed(
        self,
        full: Tensor,
        trans: Tensor,
        shape: Tensor,
        buf: dict[str, Tensor],
        with_vertices: bool,
    ) -> HandOutput:
        """full: [B, 16, 3] rotations relative to the flat template; trans [B, 3]; shape [B, 10]."""
        B = full.shape[0]
        v_shaped, J = self._rest(shape, buf)
        R = geo.axis_angle_to_matrix(full)  # [B, 16, 3, 3]
        eye = torch.eye(3, dtype=R.dtype, device=R.device)
        features = (R[:, 1:] - eye).reshape(B, -1)  # [B, 135]
        rots, locs = [R[:, 0]], [J[:, 0]]
        for k in range(1, NUM_JOINTS):
            p = self._parents[k]
            rots.append(rots[p] @ R[:, k])
            locs.append(locs[p] + (rots[p] @ (J[:, k] - J[:, p]).unsqueeze(-1)).squeeze(-1))
        G_R = torch.stack(rots, 1)  # [B, 16, 3, 3]
        joints = torch.stack(locs, 1) + trans[:, None]  # [B, 16, 3]
        t = joints - (G_R @ J.unsqueeze(-1)).squeeze(-1)
        transforms = geo.rigid(G_R, t)  # canonical → posed, trans included
        frames = geo.rigid(G_R @ buf["A"], joints)
        # Skin everything, or only the five fingertip vertices the keypoints need.
        tip_ids = list(MANO_TIP_VERTEX_IDS)
        ids: slice | list[int] = slice(None) if with_vertices else tip_ids
        offsets = torch.einsum("vcp,bp->bvc", buf["posedirs"][ids], features)
        skinned = lbs(buf["weights"][ids], transforms, v_shaped[:, ids] + offsets)
        vertices = skinned if with_vertices else None
        tips = skinned[:, tip_ids] if with_vertices else skinned
        mano21 = torch.cat([joints, tips], dim=1)  # [B, 21, 3] MANO+tips order
        keypoints = mano21[:, torch.as_tensor(KEYPOINTS_FROM_MANO21, device=full.device)]
        return HandOutput(joints, keypoints, transforms, frames, vertices)

    __call__ = forward

    def pose_to_euler(self, pose: Tensor) -> Tensor:
        """pose: [..., 16, 3] axis-angle → bone-local Euler angles [..., 15, 3] (x, y, z)."""
        if pose.shape[-2:] != (NUM_JOINTS, 3):
            raise ShapeError(f"pose must be [..., 16, 3], got {tuple(pose.shape)}")
        buf = self._buffers(pose)
        full = self._full_pose(pose, buf, self.flat_hand_mean)
        A = buf["A"][1:]  # [15, 3, 3]
        local = A.transpose(-1, -2) @ geo.axis_angle_to_matrix(full[..., 1:, :]) @ A
        return local_to_euler(local)

    def euler_to_pose(self, euler: Tensor, global_orient: Tensor) -> Tensor:
        """euler: [..., 15, 3], global_orient: [..., 3] → pose [..., 16, 3] (inverse of above)."""
        if euler.shape[-2:] != (NUM_JOINTS - 1, 3) or global_orient.shape[-1] != 3:
            raise ShapeError(
                f"euler must be [..., 15, 3] and global_orient [..., 3], got "
                f"{tuple(euler.shape)} and {tuple(global_orient.shape)}"
            )
        buf = self._buffers(euler)
        A = buf["A"][1:]
        R = A @ euler_to_local(euler) @ A.transpose(-1, -2)
        fingers = geo.matrix_to_axis_angle(R)  # [..., 15, 3]
        lead = torch.broadcast_shapes(fingers.shape[:-2], global_orient.shape[:-1])
        go = global_orient.to(fingers).expand((*lead, 3)).unsqueeze(-2)
        pose = torch.cat([go, fingers.expand(lead + fingers.shape[-2:])], dim=-2)
        return pose if self.flat_hand_mean else pose - buf["mean"]

    def rest_keypoints(self, shape: Tensor | None = None) -> Tensor:
        """[B, 21, 3] ([21, 3] for no or a 1-D shape) MediaPipe keypoints of the flat rest hand."""
        if shape is None:
            ref = torch.zeros(1, NUM_BETAS, dtype=torch.get_default_dtype())
        else:
            ref = shape if shape.dim() == 2 else shape.unsqueeze(0)
            if ref.shape[-1] != NUM_BETAS:
                raise ShapeError(f"shape must be [B, 10] or [10], got {tuple(shape.shape)}")
        v_shaped, J = self._rest(ref, self._buffers(ref))
        mano21 = torch.cat([J, v_shaped[:, list(MANO_TIP_VERTEX_IDS)]], dim=1)
        kp = mano21[:, torch.as_tensor(KEYPOINTS_FROM_MANO21, device=ref.device)]
        return kp[0] if shape is None or shape.dim() == 1 else kp

    def __repr__(self) -> str:
        pca = "yes" if self._components is not None else "no"
        return (
            f"ManoHand(side={self.side!r}, source={self.source!r}, vertices={NUM_VERTICES}, "
            f"faces={len(self._faces)}, flat_hand_mean={self.flat_hand_mean}, pca={pca})"
        )
