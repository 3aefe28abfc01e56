"""Serial-chain robot hands from a YAML file: batched torch forward kinematics and Jacobians.

A hand is a palm with C serial chains (fingers) of J revolute joints each. The YAML gives, per
chain, each joint's position (as an offset from the previous joint) and axis in the palm frame
at q = 0, plus the fingertip point; see ``leap_hand.yaml`` for the format. Kinematics use the
product of exponentials: with ``E_k = Rot(axis_k through point_k, q_k)``,

    tip(q) = E_1 E_2 … E_J · tip(0)

and the Jacobian column of joint k is ``ω'_k × (tip − r'_k)``, where ``ω'_k`` and ``r'_k`` are
joint k's axis and point moved by the joints before it. Everything is batched over B.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from gshoi.config import finite_number, read_yaml, short_repr
from gshoi.errors import FileFormatError, GshoiError, ShapeError
from gshoi.hand.topology import KEYPOINT_NAMES

_UNITS = {"mm": 1e-3, "m": 1.0}


@dataclass(frozen=True)
class JointSpec:
    """One revolute joint at q = 0 in the palm frame (metres)."""

    name: str
    offset: np.ndarray  # [3] position relative to the previous joint (or the palm origin)
    axis: np.ndarray  # [3] unit axis
    limits: tuple[float, float]  # (lo, hi) rad


@dataclass(frozen=True)
class ChainSpec:
    """A finger: joints proximal to distal and the fingertip offset from the last joint."""

    name: str
    joints: tuple[JointSpec, ...]
    tip: np.ndarray  # [3]
    retarget_scale: float | None = None  # robot/human size ratio hint for retargeting
    #: ((robot point, robot point), (human keypoint, human keypoint)): a second vector to match
    retarget_vector: tuple[tuple[str, str], tuple[str, str]] | None = None
    #: (robot point: "palm" or the chain's first joint, human keypoint): origin of the tip vector
    retarget_base: tuple[str, str] = ("palm", "wrist")

    def point_index(self, name: str) -> int:
        """Index into this chain's link points (joints proximal → distal, then ``"tip"``)."""
        names = [j.name for j in self.joints] + ["tip"]
        return names.index(name)


@dataclass(frozen=True)
class RobotSpec:
    """A robot hand read from YAML."""

    name: str
    side: str
    chains: tuple[ChainSpec, ...]
    path: str = ""


_MAX_ABS = 1e6  # largest coordinate (mm or m) of a joint offset, axis or tip


def _vec3(value, where: str) -> np.ndarray:
    ok = isinstance(value, list | tuple) and len(value) == 3
    ok = ok and all(finite_number(v) for v in value)
    arr = np.asarray(value, dtype=np.float64) if ok else None
    if arr is None or not np.isfinite(arr).all() or np.abs(arr).max() > _MAX_ABS:
        raise FileFormatError(
            f"{where}: expected 3 finite numbers (|x| ≤ {_MAX_ABS:g}), got {short_repr(value)}"
        )
    return arr


def _limit(value, where: str) -> float:
    if not finite_number(value):
        raise FileFormatError(f"{where}: expected a finite number (rad), got {short_repr(value)}")
    return float(value)


def parse_robot_spec(data: dict, path: str = "<dict>") -> RobotSpec:
    """Validate a robot-hand mapping (as loaded from YAML) into a :class:`RobotSpec`."""
    if not isinstance(data, dict):
        raise FileFormatError(f"{path}: expected a mapping at the top level")
    units = data.get("units", "m")
    if not isinstance(units, str) or units not in _UNITS:
        raise FileFormatError(
            f"{path}: field 'units' must be one of {sorted(_UNITS)}, got {short_repr(units)}"
        )
    unit = _UNITS[units]
    side = data.get("side", "right")
    if side not in ("right", "left"):
        raise FileFormatError(f"{path}: field 'side' must be 'right' or 'left', got {short_repr(side)}")
    chains_in = data.get("chains")
    if not isinstance(chains_in, dict) or not chains_in:
        raise FileFormatError(f"{path}: field 'chains' must map chain names to chains")
    chains = []
    for cname, c in chains_in.items():
        where = f"{path}: chains.{cname}"
        if not isinstance(c, dict) or not isinstance(c.get("joints"), list) or not c["joints"]:
            raise FileFormatError(f"{where}: needs a non-empty 'joints' list and a 'tip'")
        joints = []
        for i, j in enumerate(c["joints"]):
            jw = f"{where}.joints[{i}]"
            if not isinstance(j, dict) or not {"name", "offset", "axis", "limits"} <= set(j):
                raise FileFormatError(f"{jw}: needs name, offset, axis and limits")
            if not isinstance(j["name"], str):
                raise FileFormatError(f"{jw}.name: expected a string, got {short_repr(j['name'])}")
            axis = _vec3(j["axis"], f"{jw}.axis")
            n = float(np.linalg.norm(axis))
            if n < 1e-9:
                raise FileFormatError(f"{jw}.axis: must not be zero")
            lim = j["limits"]
            if not (isinstance(lim, list | tuple) and len(lim) == 2) or not (
                _limit(lim[0], f"{jw}.limits[0]") < _limit(lim[1], f"{jw}.limits[1]")
            ):
                raise FileFormatError(
                    f"{jw}.limits: expected [lo, hi] with lo < hi (rad), got {short_repr(lim)}"
                )
            joints.append(
                JointSpec(
                    name=str(j["name"]),
                    offset=_vec3(j["offset"], f"{jw}.offset") * unit,
                    axis=axis / n,
                    limits=(float(lim[0]), float(lim[1])),
                )
            )
        if "tip" not in c:
            raise FileFormatError(f"{where}: missing 'tip'")
        rs = c.get("retarget_scale")
        if rs is not None and (isinstance(rs, bool) or not isinstance(rs, int | float) or not 0 < rs < 100):
            raise FileFormatError(f"{where}.retarget_scale: expected a positive number, got {short_repr(rs)}")
        rv = c.get("retarget_vector")
        if rv is not None:
            names = [j.name for j in joints] + ["tip"]
            ok = isinstance(rv, dict) and set(rv) == {"robot", "human"}
            ok = ok and all(isinstance(rv[k], list) and len(rv[k]) == 2 for k in ("robot", "human"))
            ok = ok and all(isinstance(n, str) for k in ("robot", "human") for n in rv[k])
            if (
                not ok
                or not all(n in names for n in rv["robot"])
                or not set(rv["human"]) <= set(KEYPOINT_NAMES)
            ):
                raise FileFormatError(
                    f"{where}.retarget_vector: expected {{robot: [from, to], human: [from, to]}} with robot "
                    f"points among {names} and human keypoints among {KEYPOINT_NAMES}, got {short_repr(rv)}"
                )
            rv = (tuple(map(str, rv["robot"])), tuple(map(str, rv["human"])))
        rb = c.get("retarget_base", ["palm", "wrist"])
        if not (
            isinstance(rb, list | tuple)
            and len(rb) == 2
            and rb[0] in ("palm", joints[0].name)
            and rb[1] in KEYPOINT_NAMES
        ):
            raise FileFormatError(
                f"{where}.retarget_base: expected [palm or {joints[0].name}, a human keypoint among "
                f"{KEYPOINT_NAMES}], got {short_repr(rb)}"
            )
        tip = _vec3(c["tip"], f"{where}.tip") * unit
        chains.append(
            ChainSpec(
                str(cname),
                tuple(joints),
                tip,
                None if rs is None else float(rs),
                rv,
                (str(rb[0]), str(rb[1])),
            )
        )
    return RobotSpec(str(data.get("name", Path(path).stem)), side, tuple(chains), path)


def load_robot_spec(path: str | Path) -> RobotSpec:
    """Read a robot-hand YAML file (format: see ``leap_hand.yaml``)."""
    data = read_yaml(path, "robot hand", hint="see hardware/robots/leap_hand.yaml for the format")
    return parse_robot_spec(data, str(path))


class _Ops:
    """The few array operations forward kinematics needs, for torch and for numpy."""

    def __init__(self, sin, cos, stack, cat, cross, expand) -> None:
        self.sin, self.cos, self.stack, self.cat, self.cross, self.expand = (
            sin,
            cos,
            stack,
            cat,
            cross,
            expand,
        )


_TORCH = _Ops(
    torch.sin,
    torch.cos,
    torch.stack,
    torch.cat,
    lambda a, b: torch.linalg.cross(a, b, dim=-1),
    torch.Tensor.expand,
)


def _np_cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (3× faster than np.cross on tiny arrays)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


_NUMPY = _Ops(np.sin, np.cos, np.stack, np.concatenate, _np_cross, np.broadcast_to)


@dataclass
class ChainKinematics:
    """Forward kinematics of a batch of hand configurations."""

    tips: Tensor | np.ndarray  # [B, C, 3] fingertips, palm frame
    joints: Tensor | np.ndarray  # [B, C, J, 3] joint points (on each axis), palm frame
    axes: Tensor | np.ndarray  # [B, C, J, 3] joint axes, palm frame


class ChainHand:
    """Batched forward kinematics of a serial-chain hand.

    Args:
        spec: the robot (see :func:`load_robot_spec`).
        joint_order: names of the joints in the order of the joint vector ``q``; default: the
            chains' joints in file order.
    """

    def __init__(self, spec: RobotSpec, joint_order: Sequence[str] | None = None) -> None:
        self.spec = spec
        self.name = spec.name
        self.side = spec.side
        counts = {len(c.joints) for c in spec.chains}
        if len(counts) != 1:
            raise GshoiError(f"{spec.path}: every chain must have the same number of joints, got {counts}")
        self.num_chains = len(spec.chains)
        self.joints_per_chain = counts.pop()
        file_names = [j.name for c in spec.chains for j in c.joints]
        if len(set(file_names)) != len(file_names):
            raise GshoiError(f"{spec.path}: joint names must be unique")
        order = tuple(joint_order) if joint_order is not None else tuple(file_names)
        if sorted(order) != sorted(file_names):
            missing = sorted(set(order) ^ set(file_names))
            raise GshoiError(f"{spec.path}: joints {missing} differ from the expected joint order {order}")
        self.joint_names: tuple[str, ...] = order
        self.chain_names: tuple[str, ...] = tuple(c.name for c in spec.chains)
        idx = {n: i for i, n in enumerate(order)}
        self._perm = torch.tensor([[idx[j.name] for j in c.joints] for c in spec.chains], dtype=torch.long)
        by_name = {j.name: j for c in spec.chains for j in c.joints}
        self.limits = np.array([by_name[n].limits for n in order], dtype=np.float64)  # [N, 2]
        points = np.stack([np.cumsum([j.offset for j in c.joints], axis=0) for c in spec.chains])
        tips = np.stack([points[i, -1] + c.tip for i, c in enumerate(spec.chains)])
        axes = np.stack([[j.axis for j in c.joints] for c in spec.chains])
        K = np.zeros(axes.shape[:-1] + (3, 3))
        K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axes[..., 2], axes[..., 1], -axes[..., 0]
        K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = axes[..., 2], -axes[..., 1], axes[..., 0]
        J = self.joints_per_chain
        moves = (np.arange(J)[:, None] < np.arange(J + 1)[None, :]).astype(np.float64)[..., None]  # [J, P, 1]
        self._np = {"points": points, "tips": tips, "axes": axes, "K": K, "K2": K @ K, "moves": moves}
        self._np_consts = dict(self._np, perm=self._perm.numpy(), eye=np.eye(3))
        perm = self._perm.numpy()
        self._row_c = np.repeat(np.arange(self.num_chains), self.joints_per_chain)  # [C*J]
        self._row_j = perm.reshape(-1)  # [C*J] joint index of each (chain, joint)
        self._cache: dict[tuple, dict[str, Tensor]] = {}

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def rest_points(self) -> np.ndarray:
        """[C, J, 3] joint points at q = 0 (metres, palm frame)."""
        return self._np["points"].copy()

    @property
    def rest_tips(self) -> np.ndarray:
        """[C, 3] fingertips at q = 0."""
        return self._np["tips"].copy()

    @property
    def rest_axes(self) -> np.ndarray:
        """[C, J, 3] joint axes at q = 0."""
        return self._np["axes"].copy()

    @property
    def chain_joint_index(self) -> np.ndarray:
        """[C, J] index into q of each chain's joints, proximal to distal."""
        return self._perm.numpy().copy()

    def _c(self, like: Tensor | np.ndarray) -> dict:
        if isinstance(like, np.ndarray):
            return self._np_consts
        key = (like.device, like.dtype)
        if key not in self._cache:
            c = {k: torch.as_tensor(v, dtype=like.dtype, device=like.device) for k, v in self._np.items()}
            c["perm"] = self._perm.to(like.device)
            c["eye"] = torch.eye(3, dtype=like.dtype, device=like.device)
            self._cache[key] = c
        return self._cache[key]

    def _check(self, q: Tensor | np.ndarray) -> Tensor | np.ndarray:
        if not isinstance(q, Tensor):
            q = np.asarray(q, dtype=np.float64)
        if q.ndim == 1:
            q = q[None]
        if q.ndim != 2 or q.shape[-1] != self.num_joints:
            raise ShapeError(f"joint angles must be [B, {self.num_joints}], got {tuple(q.shape)}")
        return q

    def forward(self, q: Tensor | np.ndarray) -> ChainKinematics:
        """q: [B, N] joint angles (rad, ``joint_names`` order) → :class:`ChainKinematics`.

        A torch tensor gives tensors (differentiable, on its device and dtype); a numpy array
        gives float64 numpy arrays (the same code; faster for the retargeter's tiny batches).
        """
        q = self._check(q)
        xp = _NUMPY if isinstance(q, np.ndarray) else _TORCH
        c = self._c(q)
        qc = q[:, c["perm"]]  # [B, C, J]
        s, co = xp.sin(qc)[..., None, None], xp.cos(qc)[..., None, None]
        R = c["eye"] + s * c["K"] + (1.0 - co) * c["K2"]  # [B, C, J, 3, 3] joint rotations
        pts, ax = c["points"], c["axes"]  # [C, J, 3]
        t = pts - (R @ pts[..., None])[..., 0]  # rotation about the line through the point
        cum_R, cum_t = R[:, :, 0], t[:, :, 0]
        joints, axes = [xp.expand(pts[:, 0], cum_t.shape)], [xp.expand(ax[:, 0], cum_t.shape)]
        for k in range(1, self.joints_per_chain):
            joints.append((cum_R @ pts[:, k, :, None])[..., 0] + cum_t)
            axes.append((cum_R @ ax[:, k, :, None])[..., 0])
            cum_t = (cum_R @ t[:, :, k, :, None])[..., 0] + cum_t
            cum_R = cum_R @ R[:, :, k]
        tips = (cum_R @ c["tips"][..., None])[..., 0] + cum_t
        return ChainKinematics(tips, xp.stack(joints, 2), xp.stack(axes, 2))

    __call__ = forward

    def fingertips(self, q: Tensor | np.ndarray) -> Tensor | np.ndarray:
        """q: [B, N] → fingertips [B, C, 3] (metres, palm frame, ``chain_names`` order)."""
        return self.forward(q).tips

    def link_points(self, q: Tensor | np.ndarray) -> Tensor | np.ndarray:
        """q: [B, N] → [B, C, J + 1, 3]: each chain's joint points, then its fingertip."""
        k = self.forward(q)
        xp = _NUMPY if isinstance(k.tips, np.ndarray) else _TORCH
        return xp.cat([k.joints, k.tips[:, :, None]], 2)

    def points_and_jacobian(self, q: Tensor | np.ndarray) -> tuple:
        """q: [B, N] → link points [B, C, J + 1, 3] (joint points, then the tip) and their dense
        Jacobian d points / d q: [B, C, J + 1, 3, N]. Joint k moves the points distal to it."""
        q = self._check(q)
        k = self.forward(q)
        xp = _NUMPY if isinstance(q, np.ndarray) else _TORCH
        pts = xp.cat([k.joints, k.tips[:, :, None]], 2)  # [B, C, P, 3], P = J + 1
        c = self._c(q)
        cols = xp.cross(k.axes[:, :, :, None], pts[:, :, None] - k.joints[:, :, :, None])  # [B, C, J, P, 3]
        cols = cols * c["moves"]  # joint j moves point p only if j < p
        B, C, J, P = q.shape[0], self.num_chains, self.joints_per_chain, self.joints_per_chain + 1
        if xp is _NUMPY:
            jac = np.zeros((B, C, P, 3, self.num_joints))
            jac[:, self._row_c, :, :, self._row_j] = cols.transpose(1, 2, 0, 3, 4).reshape(C * J, B, P, 3)
            return pts, jac
        jac = q.new_zeros(B, C, P, 3, self.num_joints)
        idx = c["perm"].view(1, C, 1, 1, J).expand(B, C, P, 3, J)
        jac.scatter_(4, idx, cols.permute(0, 1, 3, 4, 2))
        return pts, jac

    def tips_and_jacobian(self, q: Tensor | np.ndarray) -> tuple:
        """q: [B, N] → tips [B, C, 3] and the dense Jacobian d tips / d q: [B, C, 3, N]."""
        pts, jac = self.points_and_jacobian(q)
        return pts[:, :, -1], jac[:, :, -1]

    def clip(self, q: np.ndarray) -> np.ndarray:
        """Clip joint angles [..., N] into the joint limits."""
        return np.clip(q, self.limits[:, 0], self.limits[:, 1])

    def __repr__(self) -> str:
        return f"ChainHand({self.name!r}, chains={self.chain_names}, joints={self.num_joints})"
