"""Human hand → LEAP hand joint angles by vector optimisation (DexPilot-style), in real time.

Per frame:

1. The human keypoints (21, MediaPipe order, metres, any position and orientation in gshoi's
   frame) go into the canonical hand frame (wrist at the origin, +x to the fingers, +y the palm
   normal, +z to the thumb) by a Kabsch fit of the wrist and four MCPs onto the built-in hand's
   rest palm. A left hand is mirrored first (the LEAP hand is a right hand).
2. Targets, per robot chain (the robot file's ``retarget_*`` keys): the fingertip at
   ``robot base + scale · (human tip − human base)``, where the base is the finger's MCP for
   index, middle and ring (so the LEAP's wider palm does not bend fingers sideways) and the
   wrist for the thumb; a second vector (MCP → PIP; thumb MCP → IP) times the same scale, which
   fixes each finger's redundant 4th joint; and, when the human pinches (thumb–fingertip gap
   below ``pinch_distance``), the thumb → fingertip vector, weighted up and shrunk to contact.
   The pinky is ignored (the LEAP hand has 4 fingers) except that its MCP helps fix the palm.
3. A damped Gauss-Newton (Levenberg-Marquardt) solve on the 16 joint angles with analytic
   Jacobians, box-constrained by projection, plus a small pull towards the previous solution
   (smooths the output and picks one solution where several fit). Warm-started from the last
   frame; a cold start (first frame or after :meth:`LeapRetargeter.reset`) solves from 16 seeds
   in one batch, keeps the best seed per finger and polishes that.
4. An exponential low-pass filter on the output. Non-finite input holds the last output; a
   non-finite fingertip alone holds that finger.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from gshoi.config import finite_number, read_yaml
from gshoi.errors import FileFormatError, GshoiError, ShapeError
from gshoi.hand.topology import FINGER_KEYPOINTS, KEYPOINT_NAMES, NUM_KEYPOINTS
from hardware.constants import LEAP_JOINT_NAMES
from hardware.robots.chain import ChainHand, load_robot_spec
from hardware.robots.ik import kabsch_rotation, projected_lm
from hardware.robots.leap_hand import LEAP_YAML

log = logging.getLogger(__name__)

#: Keypoints (MediaPipe order) that fix the palm frame: wrist, index/middle/ring/pinky MCP.
PALM_KEYPOINTS = (0, 5, 9, 13, 17)
#: Keypoint coordinates at or beyond this (m) are treated like NaN (missing).
MAX_COORD = 1e3
_HUMAN_FINGERS = ("thumb", "index", "middle", "ring", "pinky")


def _human_rest_keypoints() -> np.ndarray:
    """[21, 3] rest keypoints of the built-in (mid-size adult) right hand, canonical frame."""
    from gshoi.hand.anatomy import rest_skeleton

    return np.asarray(rest_skeleton()[0], dtype=np.float64)


@dataclass
class RetargetConfig:
    """Settings of :class:`LeapRetargeter` (all lengths in metres, angles in radians).

    Attributes:
        robot: ``"leap_hand"`` or a path to a robot-hand YAML (see ``hardware/robots``).
        scale: robot/human size ratio applied to the human vectors: ``"auto"`` (per chain, the
            robot file's ``retarget_scale`` where it gives one, else the robot's base → tip
            distance at q = 0 over the built-in hand's base → tip distance at rest; LEAP: index
            1.41, middle 1.27, ring 1.35, thumb 1.0), one number, or one per robot chain (in the
            robot file's chain order).
        tip_weight: weight of the fingertip residuals.
        vector_weight: weight of each chain's second vector (the robot file's
            ``retarget_vector``: LEAP MCP → PIP ↔ human MCP → PIP, thumb mcp → ipl ↔ MCP → IP),
            which settles each finger's redundant degree of freedom in a human-like way. Both
            ends lie on one robot link (nearly), so its length is fixed and in effect only its
            direction is matched (0 disables).
        pair_weight: weight of the thumb → fingertip residuals (target: the human's thumb →
            fingertip vector times the finger's scale) while the human's fingertips are apart.
            Default 0: apart, the per-finger tip targets already say where the tips go, and the
            thumb → tip vectors (the thumb is mapped from the wrist, the fingers from their
            MCPs) would only bend the fingers towards an unreachable thumb target.
        pinch_weight: weight of a thumb → fingertip residual at human contact; it grows linearly
            from ``pair_weight`` as the human gap closes below ``pinch_distance``.
        pinch_distance: human thumb–fingertip distance below which a pinch is assumed: the
            target gap also shrinks (quadratically, to 0 at contact). 0 disables both.
        regularization: weight (m/rad) of the pull towards the previous solution.
        iterations: LM iterations at most per warm-started frame.
        cold_iterations: LM iterations at most for the multi-seed stage of a cold start (it
            stops early once every finger has a seed that reaches its target).
        cold_seeds: number of starting points solved in one batch on a cold start.
        tolerance: stop when no joint moves more than this (rad) in an accepted step.
        damping: initial Levenberg-Marquardt damping (relative to diag(JᵀJ)).
        filter_alpha: exponential low-pass on the output, y += alpha·(q − y); 1 = off.
        joint_limits: optional tighter limits {joint name: [lo, hi]} inside the robot's own.
    """

    robot: str = "leap_hand"
    scale: str | float | tuple[float, ...] = "auto"
    tip_weight: float = 1.0
    vector_weight: float = 0.5
    pair_weight: float = 0.0
    pinch_weight: float = 5.0
    pinch_distance: float = 0.03
    regularization: float = 2e-3
    iterations: int = 6
    cold_iterations: int = 100
    cold_seeds: int = 16
    tolerance: float = 1e-4
    damping: float = 1e-3
    filter_alpha: float = 0.5
    joint_limits: dict[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        def positive(name: str, allow_zero: bool = False) -> None:
            v = getattr(self, name)
            if not finite_number(v):  # (np.isfinite raised TypeError on ints beyond float range)
                raise GshoiError(f"retarget config: {name} must be a number, got {v!r}")
            if v < 0 or (v == 0 and not allow_zero):
                raise GshoiError(f"retarget config: {name} must be {'≥' if allow_zero else '>'} 0, got {v}")
            setattr(self, name, float(v))

        for name in ("tip_weight", "tolerance"):
            positive(name)
        for name in (
            "vector_weight",
            "pair_weight",
            "pinch_weight",
            "pinch_distance",
            "regularization",
            "damping",
        ):
            positive(name, allow_zero=True)
        for name in ("iterations", "cold_iterations", "cold_seeds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise GshoiError(f"retarget config: {name} must be an integer ≥ 1, got {v!r}")
        a = self.filter_alpha
        if isinstance(a, bool) or not isinstance(a, int | float) or not 0.0 < a <= 1.0:
            raise GshoiError(f"retarget config: filter_alpha must be in (0, 1] (1 = no filter), got {a!r}")
        self.filter_alpha = float(a)
        if isinstance(self.scale, str):
            if self.scale != "auto":
                raise GshoiError(
                    f"retarget config: scale must be 'auto', a number or a list, got {self.scale!r}"
                )
        else:
            try:
                s = np.atleast_1d(np.asarray(self.scale, dtype=np.float64))
            except (TypeError, ValueError, OverflowError):
                s = np.array([np.nan])
            if s.ndim != 1 or not np.isfinite(s).all() or (s <= 0).any():
                raise GshoiError(f"retarget config: scale must be positive, got {self.scale!r}")
            self.scale = float(s[0]) if s.size == 1 else tuple(float(x) for x in s)
        if not isinstance(self.robot, str | Path):
            raise GshoiError(f"retarget config: robot must be 'leap_hand' or a YAML path, got {self.robot!r}")
        self.robot = str(self.robot)
        if not isinstance(self.joint_limits, dict):
            raise GshoiError("retarget config: joint_limits must map joint names to [lo, hi]")
        lims = {}
        for k, v in self.joint_limits.items():
            try:
                lo_hi = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError, OverflowError):
                lo_hi = np.array([np.nan])
            if lo_hi.shape != (2,) or not np.isfinite(lo_hi).all() or not lo_hi[0] < lo_hi[1]:
                raise GshoiError(
                    f"retarget config: joint_limits.{k} must be [lo, hi] with lo < hi, got {v!r}"
                )
            lims[str(k)] = (float(lo_hi[0]), float(lo_hi[1]))
        self.joint_limits = lims

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> RetargetConfig:
        """A config from a mapping; unknown keys are an error naming ``source``."""
        if not isinstance(data, dict):
            raise FileFormatError(f"{source}: retarget config must be a mapping")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise FileFormatError(f"{source}: unknown retarget setting(s) {unknown}; known: {sorted(known)}")
        data = dict(data)
        if isinstance(data.get("scale"), list):
            data["scale"] = tuple(data["scale"])
        try:
            return cls(**data)
        except GshoiError as exc:
            raise FileFormatError(f"{source}: {exc}") from exc

    @classmethod
    def from_yaml(cls, path: str | Path) -> RetargetConfig:
        """Read a config from YAML: the mapping itself or under a top-level ``retarget`` key."""
        data = read_yaml(path, "retarget config")
        if isinstance(data.get("retarget"), dict):
            data = data["retarget"]
        return cls.from_dict(data, str(path))

    def to_dict(self) -> dict:
        d = asdict(self)
        if isinstance(d["scale"], tuple):
            d["scale"] = list(d["scale"])
        d["joint_limits"] = {k: list(v) for k, v in d["joint_limits"].items()}
        return d


class LeapRetargeter:
    """Human keypoints or poses → LEAP hand joint angles (rad, LEAP_JOINT_NAMES order).

    Not thread-safe: one instance per stream (it keeps the warm start and the filter state).

    ``solver``: ``"numba"`` (default) solves warm-started frames with the compiled kernel of
    :mod:`hardware.robots._retarget_numba` (~0.05 ms); ``"numpy"`` with the
    batched numpy code, the reference the kernel is tested against. Cold starts (the
    multi-seed batch) always use numpy.
    """

    def __init__(self, config: RetargetConfig | None = None, *, solver: str = "numba") -> None:
        if solver not in ("numba", "numpy"):
            raise GshoiError(f"retarget solver must be 'numba' or 'numpy', got {solver!r}")
        self.solver = solver
        self.config = cfg = config if config is not None else RetargetConfig()
        if cfg.robot in ("leap_hand", "leap"):
            self.robot = ChainHand(load_robot_spec(LEAP_YAML), joint_order=LEAP_JOINT_NAMES)
        else:
            self.robot = ChainHand(load_robot_spec(cfg.robot))
        bad = [c for c in self.robot.chain_names if c not in _HUMAN_FINGERS]
        if bad:
            raise GshoiError(
                f"{self.robot.spec.path}: chains {bad} have no human counterpart; "
                f"name chains after {_HUMAN_FINGERS}"
            )
        self.joint_names = self.robot.joint_names
        lim = self.robot.limits.copy()
        for name, (lo, hi) in cfg.joint_limits.items():
            if name not in self.joint_names:
                raise GshoiError(f"retarget config: joint_limits names unknown joint {name!r}")
            i = self.joint_names.index(name)
            if lo < lim[i, 0] - 1e-9 or hi > lim[i, 1] + 1e-9:
                raise GshoiError(
                    f"retarget config: joint_limits.{name} = [{lo}, {hi}] leaves the robot's range "
                    f"[{lim[i, 0]}, {lim[i, 1]}]"
                )
            lim[i] = (lo, hi)
        self.limits = lim  # [N, 2]
        chains = self.robot.chain_names
        self._tip_kp = np.array([FINGER_KEYPOINTS[c][3] for c in chains])  # human tip keypoint per chain
        # Origin of each chain's tip vector: a fixed robot point (palm origin or the first joint's
        # point) and a human keypoint (wrist or the finger's MCP): robot files' retarget_base.
        self._base_kp = np.zeros(len(chains), dtype=np.int64)
        self._base_pt = np.zeros((len(chains), 3))
        # Optional second vector per chain (robot files' retarget_vector), e.g. MCP → PIP.
        self._vec_pt = np.zeros((len(chains), 2), dtype=np.int64)  # into the chain's link points
        self._vec_kp = np.zeros((len(chains), 2), dtype=np.int64)
        self._has_vec = np.zeros(len(chains), dtype=bool)
        for i, ch in enumerate(self.robot.spec.chains):  # names were checked by parse_robot_spec
            robot_pt, kp_name = ch.retarget_base
            self._base_kp[i] = KEYPOINT_NAMES.index(kp_name)
            self._base_pt[i] = 0.0 if robot_pt == "palm" else self.robot.rest_points[i, 0]
            if ch.retarget_vector is not None:
                robot_pts, human_kps = ch.retarget_vector
                self._vec_pt[i] = [ch.point_index(n) for n in robot_pts]
                self._vec_kp[i] = [KEYPOINT_NAMES.index(k) for k in human_kps]
                self._has_vec[i] = True
        self._thumb = chains.index("thumb") if "thumb" in chains else -1
        self._pairs = (
            np.array([i for i, c in enumerate(chains) if c != "thumb"]) if self._thumb >= 0 else None
        )
        rest = _human_rest_keypoints()
        self._palm_ref = rest[list(PALM_KEYPOINTS)] - rest[0]  # [5, 3]
        self._eye = np.eye(self.robot.num_joints)
        self._chain_idx = np.arange(self.robot.num_chains)
        self.scales = self._resolve_scales(cfg.scale, rest)  # [C]
        self._seeds = self._make_seeds(cfg.cold_seeds)  # [S, N]
        self._kernel = self._kernel_consts() if solver == "numba" else None
        self._stats = {"frames": 0, "held": 0, "cold_starts": 0, "iterations": 0, "solve_s": 0.0}
        self.last_info: dict = {}
        self.reset()

    # -- set-up ----------------------------------------------------------------------------
    def _resolve_scales(self, scale, rest: np.ndarray) -> np.ndarray:
        C = self.robot.num_chains
        if isinstance(scale, str):  # auto
            human = np.linalg.norm(rest[self._tip_kp] - rest[self._base_kp], axis=1)
            s = np.linalg.norm(self.robot.rest_tips - self._base_pt, axis=1) / human
            hint = [c.retarget_scale for c in self.robot.spec.chains]
            return np.array([s[i] if h is None else h for i, h in enumerate(hint)])
        s = np.atleast_1d(np.asarray(scale, dtype=np.float64))
        if s.size == 1:
            return np.full(C, float(s[0]))
        if s.size != C:
            raise GshoiError(
                f"retarget config: scale has {s.size} values, the robot has {C} chains "
                f"{self.robot.chain_names}"
            )
        return s.copy()

    def _make_seeds(self, n: int) -> np.ndarray:
        """[n, N] cold-start seeds: the flat hand, then fixed pseudo-random in-limit hands."""
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        zero = np.clip(np.zeros_like(lo), lo, hi)
        rng = np.random.default_rng(20230707)  # fixed: the seeds are part of the method
        rand = lo + (hi - lo) * (0.1 + 0.8 * rng.random((n - 1, lo.size)))
        return np.concatenate([zero[None], rand])

    def _kernel_consts(self) -> dict:
        """Arrays the numba kernel reads (contiguous, fixed dtypes), and its output buffers."""
        c = self.robot._np_consts
        C, J = self.robot.num_chains, self.robot.joints_per_chain
        pts = np.ascontiguousarray
        return {
            "perm": pts(c["perm"], dtype=np.int64),
            "points": pts(c["points"], dtype=np.float64),
            "axes": pts(c["axes"], dtype=np.float64),
            "tips": pts(c["tips"], dtype=np.float64),
            "lo": pts(self.limits[:, 0]),
            "hi": pts(self.limits[:, 1]),
            "vec_pt": pts(self._vec_pt, dtype=np.int64),
            "pairs": pts(self._pairs if self._pairs is not None else np.zeros(0), dtype=np.int64),
            "thumb": max(self._thumb, 0),
            "q_out": np.empty(self.robot.num_joints),
            "tips_out": np.empty((C, 3)),
            "empty3": np.zeros((0, 3)),
            "empty": np.zeros(0),
            "no_pairs": np.zeros(0, dtype=np.int64),
            "J": J,
        }

    def warmup(self) -> float:
        """Compile (or load from numba's cache) the warm-start kernel; returns the seconds it took.

        The first warm-started frame does this anyway; a control loop calls it before it starts.
        """
        t0 = time.perf_counter()
        if self._kernel is not None:
            tg = self.targets(_human_rest_keypoints())
            self._solve_kernel(self.rest, tg)
        return time.perf_counter() - t0

    def _solve_kernel(
        self, prev: np.ndarray, tg: dict[str, np.ndarray]
    ) -> tuple[np.ndarray, float, int, np.ndarray]:
        """The warm-started solve from ``prev`` [N] with the numba kernel → q [N], cost,
        iterations, fingertips [C, 3] at q."""
        from hardware.robots._retarget_numba import solve_warm

        k, cfg = self._kernel, self.config
        has_vec, has_pair = "vecs" in tg, "pairs" in tg
        cost, it = solve_warm(
            prev,
            prev,
            cfg.regularization,
            k["lo"],
            k["hi"],
            cfg.iterations,
            cfg.damping,
            cfg.tolerance,
            k["perm"],
            k["points"],
            k["axes"],
            k["tips"],
            tg["tips"],
            tg["tip_w"],
            k["vec_pt"],
            tg["vecs"] if has_vec else k["empty3"],
            tg["vec_w"] if has_vec else k["empty"],
            k["thumb"],
            k["pairs"] if has_pair else k["no_pairs"],
            tg["pairs"] if has_pair else k["empty3"],
            tg["pair_w"] if has_pair else k["empty"],
            k["q_out"],
            k["tips_out"],
        )
        return k["q_out"].copy(), float(cost), int(it), k["tips_out"].copy()

    def reset(self) -> None:
        """Forget the warm start and the filter state (the next frame is a cold start)."""
        self._q: np.ndarray | None = None  # last solution (unfiltered)
        self._y: np.ndarray | None = None  # last output (filtered)

    @property
    def rest(self) -> np.ndarray:
        """[N] the output before any valid frame: the flat hand (0) clipped into the limits."""
        return np.clip(np.zeros(self.robot.num_joints), self.limits[:, 0], self.limits[:, 1])

    def stats(self) -> dict:
        """Counters: frames, held (non-finite input), cold starts, mean iterations and solve time."""
        s = dict(self._stats)
        n = max(s["frames"] - s["held"], 1)
        s["mean_iterations"] = s["iterations"] / n
        s["mean_solve_ms"] = 1e3 * s["solve_s"] / n
        return s

    # -- human side ------------------------------------------------------------------------
    def human_frame(self, keypoints: np.ndarray) -> np.ndarray | None:
        """keypoints [21, 3] (right hand) → the same in the canonical hand frame, or None.

        None when the wrist or more than two of the four MCPs are not finite.
        """
        palm = keypoints[list(PALM_KEYPOINTS)]
        ok = np.isfinite(palm).all(1)
        if not ok[0] or ok.sum() < 3:
            return None
        try:
            R = kabsch_rotation(self._palm_ref[ok], palm[ok] - palm[0])
        except np.linalg.LinAlgError:
            return None
        return (keypoints - keypoints[0]) @ R  # rows: Rᵀ (k − wrist)

    def targets(self, local: np.ndarray) -> dict[str, np.ndarray]:
        """Canonical-frame keypoints [21, 3] → solver targets and weights (see the module doc)."""
        cfg = self.config
        tips = local[self._tip_kp]  # [C, 3] human tips
        vec = tips - local[self._base_kp]  # [C, 3] human base (wrist or MCP) → tip
        valid = np.isfinite(vec).all(1)
        T = np.where(valid[:, None], self._base_pt + vec * self.scales[:, None], 0.0)
        out = {"tips": T, "tip_w": np.where(valid, cfg.tip_weight, 0.0)}
        if cfg.vector_weight > 0 and self._has_vec.any():
            v = local[self._vec_kp[:, 1]] - local[self._vec_kp[:, 0]]  # [C, 3] e.g. MCP → PIP
            vv = self._has_vec & np.isfinite(v).all(1) & valid  # a lost tip holds its finger
            out["vecs"] = np.where(vv[:, None], v * self.scales[:, None], 0.0)
            out["vec_w"] = np.where(vv, cfg.vector_weight, 0.0)
        pinch = cfg.pinch_distance > 0 and cfg.pinch_weight > 0
        if self._pairs is not None and (cfg.pair_weight > 0 or pinch):
            th, pr = self._thumb, self._pairs
            gap = tips[pr] - tips[th]  # [F, 3] human thumb → fingertip
            d = np.linalg.norm(gap, axis=1)
            P = gap * self.scales[pr, None]
            w = np.full(len(pr), cfg.pair_weight)
            if pinch:
                close = np.clip(1.0 - d / cfg.pinch_distance, 0.0, 1.0)
                P = P * (1.0 - close)[:, None]  # the gap shrinks quadratically to 0 at contact
                w = w + (cfg.pinch_weight - cfg.pair_weight) * close
            pv = valid[pr] & valid[th] & np.isfinite(d)
            out["pairs"] = np.where(pv[:, None], P, 0.0)
            out["pair_w"] = np.where(pv, w, 0.0)
        return out

    # -- solver (numpy: see hardware.robots.ik for why) --------------------------------------
    def _residuals(self, q: np.ndarray, tg: dict[str, np.ndarray], anchor: np.ndarray | None):
        """q: [B, N] → residuals [B, R] and Jacobian [B, R, N]."""
        pts, JP = self.robot.points_and_jacobian(q)  # [B, C, P, 3], [B, C, P, 3, N]
        tips, J = pts[:, :, -1], JP[:, :, -1]
        B, N = q.shape
        wt = tg["tip_w"][None, :, None]
        res = [(wt * (tips - tg["tips"])).reshape(B, -1)]
        jac = [(wt[..., None] * J).reshape(B, -1, N)]
        if "vecs" in tg:
            ci, a, b = self._chain_idx, self._vec_pt[:, 0], self._vec_pt[:, 1]
            wv = tg["vec_w"][None, :, None]
            res.append((wv * (pts[:, ci, b] - pts[:, ci, a] - tg["vecs"])).reshape(B, -1))
            jac.append((wv[..., None] * (JP[:, ci, b] - JP[:, ci, a])).reshape(B, -1, N))
        if "pairs" in tg:
            th, pr = self._thumb, self._pairs
            wp = tg["pair_w"][None, :, None]
            res.append((wp * (tips[:, pr] - tips[:, th : th + 1] - tg["pairs"])).reshape(B, -1))
            jac.append((wp[..., None] * (J[:, pr] - J[:, th : th + 1])).reshape(B, -1, N))
        lam = self.config.regularization
        if lam > 0 and anchor is not None:
            res.append(lam * (q - anchor))
            jac.append(np.broadcast_to(lam * self._eye, (B, N, N)))
        return np.concatenate(res, 1), np.concatenate(jac, 1)

    def _solve(
        self,
        q0: np.ndarray,
        anchor: np.ndarray | None,
        tg: dict[str, np.ndarray],
        iters: int,
        chain_tol: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """Projected LM from q0 [B, N] → q [B, N], cost [B], iterations used.

        With ``chain_tol`` (m), also stop once every chain's tip (and second-vector) residual is
        below it in at least one batch member (the multi-seed cold start).
        """
        cfg = self.config
        stop = None
        if chain_tol is not None:
            C = self.robot.num_chains
            k = 2 if "vecs" in tg else 1  # residual layout: tips [3C], then vecs [3C]

            def stop(r: np.ndarray) -> bool:
                per_chain = np.linalg.norm(r[:, : 3 * C * k].reshape(-1, k, C, 3), axis=-1).max(1)
                return bool((per_chain.min(0) < chain_tol * cfg.tip_weight).all())

        q, cost, _, it = projected_lm(
            lambda x: self._residuals(x, tg, anchor),
            q0,
            self.limits[:, 0],
            self.limits[:, 1],
            iters,
            damping=cfg.damping,
            tolerance=cfg.tolerance,
            stop=stop,
        )
        return q, cost, it

    def _cold_start(self, tg: dict[str, np.ndarray]) -> tuple[np.ndarray, float, int]:
        """Solve from every seed without the pair terms and the regularisation (the fingers then
        decouple), keep the best seed per finger, then polish with the full objective."""
        seeds = self._seeds
        solo = {k: v for k, v in tg.items() if k not in ("pairs", "pair_w")}
        q, _, it1 = self._solve(seeds, None, solo, self.config.cold_iterations, chain_tol=1e-5)
        pts = self.robot.link_points(q)  # [S, C, P, 3]
        err = tg["tip_w"] ** 2 * ((pts[:, :, -1] - tg["tips"]) ** 2).sum(-1)  # [S, C]
        if "vecs" in tg:
            ci, a, b = self._chain_idx, self._vec_pt[:, 0], self._vec_pt[:, 1]
            err = err + tg["vec_w"] ** 2 * ((pts[:, ci, b] - pts[:, ci, a] - tg["vecs"]) ** 2).sum(-1)
        best = err.argmin(0)  # [C]
        idx = self.robot.chain_joint_index  # [C, J]
        q0 = np.empty(self.robot.num_joints)
        for c in range(self.robot.num_chains):
            q0[idx[c]] = q[best[c], idx[c]]
        q, cost, it2 = self._solve(q0[None], q0[None], tg, self.config.iterations)
        return q[0].copy(), float(cost[0]), it1 + it2

    # -- public API ------------------------------------------------------------------------
    def retarget(self, keypoints: np.ndarray, *, side: str = "right") -> np.ndarray:
        """keypoints: [21, 3] metres in gshoi's frame (MediaPipe order) → joint angles [N] (rad).

        Non-finite (or beyond ``MAX_COORD``) wrist, too few finite MCPs or no finite fingertip
        hold the last output (the flat hand before the first valid frame); a non-finite
        fingertip alone holds that finger. The pinky is not used (the LEAP hand has no fifth
        finger), except its MCP, which helps fix the palm frame.
        """
        if side not in ("right", "left"):
            raise GshoiError(f"hand side must be 'right' or 'left', got {side!r}")
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.shape != (NUM_KEYPOINTS, 3):
            raise ShapeError(f"keypoints must be [21, 3] (MediaPipe order), got {kp.shape}")
        self._stats["frames"] += 1
        kp = np.where(np.abs(kp) < MAX_COORD, kp, np.nan)  # absurd coordinates count as missing
        if side == "left":
            kp = kp * np.array([1.0, 1.0, -1.0])  # mirror image of a left hand is a right hand
        local = self.human_frame(kp)
        if local is None or not np.isfinite(local[self._tip_kp]).any():
            return self._hold("non-finite palm keypoints or no finite fingertip")
        t0 = time.perf_counter()
        tg = self.targets(local)
        cold = self._q is None
        tips = None
        if cold:
            self._stats["cold_starts"] += 1
            q_sol, cost_sol, it = self._cold_start(tg)
        elif self._kernel is not None:
            q_sol, cost_sol, it, tips = self._solve_kernel(self._q, tg)
        else:
            prev = self._q[None]
            q, cost, it = self._solve(prev, prev, tg, self.config.iterations)
            q_sol, cost_sol = q[0].copy(), float(cost[0])
        q_sol = np.clip(q_sol, self.limits[:, 0], self.limits[:, 1])
        if not np.isfinite(q_sol).all():  # cannot happen with finite targets; never emit NaN
            return self._hold("solver produced non-finite angles")
        self._q = q_sol
        a = self.config.filter_alpha
        y = q_sol if self._y is None else self._y + a * (q_sol - self._y)
        self._y = np.clip(y, self.limits[:, 0], self.limits[:, 1])
        dt = time.perf_counter() - t0
        self._stats["iterations"] += it
        self._stats["solve_s"] += dt
        if tips is None:
            tips = self.robot.fingertips(q_sol[None])[0]
        err = np.linalg.norm(tips - tg["tips"], axis=1)
        self.last_info = {
            "held": False,
            "cold": cold,
            "iterations": it,
            "cost": cost_sol,
            "tip_error_m": np.where(tg["tip_w"] > 0, err, np.nan),
            "solve_s": dt,
        }
        return self._y.copy()

    def _hold(self, why: str) -> np.ndarray:
        self._stats["held"] += 1
        if self._stats["held"] == 1 or self._stats["held"] % 100 == 0:
            log.warning("retarget: %s; holding the last output (%d held so far)", why, self._stats["held"])
        self.last_info = {"held": True, "cold": False, "iterations": 0, "reason": why}
        return (self.rest if self._y is None else self._y).copy()

    def retarget_pose(
        self,
        hand,
        pose: Tensor | np.ndarray,
        trans: Tensor | np.ndarray | None = None,
        shape: Tensor | np.ndarray | None = None,
    ) -> np.ndarray:
        """A hand-model pose ([16, 3] axis-angle, trans [3], shape [S]) → joint angles [N].

        Runs the hand's forward kinematics and retargets its keypoints (side from ``hand.side``).
        """

        def t(x):
            if x is None or isinstance(x, Tensor):
                return None if x is None else x.detach().float().cpu()
            return torch.as_tensor(np.asarray(x, dtype=np.float32))

        pose_t = t(pose)
        if pose_t.shape != (16, 3):
            raise ShapeError(f"pose must be [16, 3] axis-angle, got {tuple(pose_t.shape)}")
        trans_t = t(trans)
        with torch.no_grad():
            out = hand.forward(
                pose_t.unsqueeze(0), None if trans_t is None else trans_t.reshape(1, 3), t(shape)
            )
        kp = out.keypoints[0].double().numpy()
        return self.retarget(kp, side=getattr(hand, "side", "right"))

    def fingertips(self, q: np.ndarray) -> np.ndarray:
        """Joint angles [N] or [B, N] → robot fingertips [C, 3] / [B, C, 3] (palm frame, m)."""
        q = np.asarray(q, dtype=np.float64)
        tips = self.robot.fingertips(q.reshape(-1, self.robot.num_joints))
        return tips[0] if q.ndim == 1 else tips


__all__: Sequence[str] = [
    "PALM_KEYPOINTS",
    "LeapRetargeter",
    "RetargetConfig",
]
