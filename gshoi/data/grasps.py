"""Grasp synthesis for the synthetic benchmark: power, precision, pinch and lateral grasps.

For each candidate (:func:`synthesize_grasps`):

1. **Placement** (:class:`~gshoi.data.grasp_geometry.PlacementSampler`): many seeded
   (surface point, normal, horizontal finger direction) candidates are scored by the object's
   section in the curl plane (width ≤ 7.5 cm for power, the tip gap 1–8 cm otherwise), upright
   objects approached from the side at 30–70 % height or from above, and those whose open or
   fist hand would reach below the table (z = 0) dropped. The palm faces the chosen point,
   touching it (power) or backed off by a kind-dependent offset; it is backed off further until
   the palm's skin is outside the object. Fingers close until they touch the object or the
   table; a cheap contact/opposition pre-check then drops hopeless candidates before the
   refinement (most of the cost).
2. **Refinement** (like :func:`sim.constructed_grasp.wrap_grasp`, but on the hand's own skin): a few
   rounds of (a) per finger segment, the skin vertex nearest the object; contact segments
   of the kind are moved along the surface normal so that this vertex sits ``CONTACT_DEPTH``
   inside, every other segment whose skin is deeper than ``PUSH_DEPTH`` is pushed out;
   (b) :func:`gshoi.hand.fit.fit_pose` to those keypoint targets with the palm held. Between
   rounds, non-contact fingers get the natural DIP ≈ ⅔ PIP coupling. Joint angles are clamped
   to the hand's limits and a final push-out pass removes residual penetration.
3. **Checks.** ≥ 3 fingers with skin within ``CONTACT_MM`` of the surface, opposing contacts,
   no skin below the table (``TABLE_TOL``), skin penetration ≤ ``MAX_PEN_MM`` on every frame of the sequence
   (:mod:`gshoi.data.grasp_sequence`).
4. **accept** (the MuJoCo six-direction test, injected from outside) on the sequence.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh

from gshoi.data.grasp_geometry import (
    PlacementSampler,
    SkinSegments,
    palm_point,
    segment_keypoints,
    unit,
    wrist_rotation,
)
from gshoi.data.grasp_sequence import make_sequence
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.geometry import matrix_to_axis_angle
from gshoi.hand.fit import PALM_KEYPOINTS, fit_pose
from gshoi.hand.poses import named_euler
from gshoi.hand.topology import FINGER_JOINTS, FINGERS, NUM_JOINTS, NUM_KEYPOINTS
from gshoi.mesh import MeshSDF

log = logging.getLogger(__name__)

GRASP_KINDS = ("power", "precision", "pinch", "lateral")
CONTACT_DEPTH = 3e-4  # m: contact segments are fitted this far inside (the simulator's grip)
PUSH_DEPTH = 4e-4  # m: any other segment deeper than this is pushed out
MAX_PEN_MM = 1.0
CONTACT_MM = 2.0
MIN_FINGERS = 3
OPPOSITION = 0.3
PRE_CONTACT_MM = 4.0  # pre-check after closing, before the refinement: looser than the final check
PRE_OPPOSITION = 0.1
TABLE_TOL = 1e-3  # m: no skin vertex below the table (z = 0) by more than this
#: Default attempt schedule when ``kinds`` is None: every other attempt is a power grasp, because
#: fingertip grasps pass the six-direction test far less often (see docs/grasps.md).
DEFAULT_SCHEDULE = ("power", "precision", "power", "pinch", "power", "lateral")


@dataclass(frozen=True)
class KindSpec:
    """How one grasp kind is placed, closed and which finger segments must touch."""

    init_pose: str  # named pose the fingers start from (placement)
    init_scale: float  # fraction of that pose's angles (smaller = more open)
    close_pose: str  # named pose the closing fingers move towards
    close_scale: float  # its angles × this (clamped to the limits)
    close_fingers: tuple[str, ...]  # fingers closed until their skin touches (others stay)
    palm_offset: tuple[float, float]  # m, palm distance from the surface (lo, hi)
    palm_fraction: float  # palm point over the surface point, wrist (0) to MCPs (1)
    contacts: tuple[int, ...]  # MANO joints whose distal segment is pulled onto the surface


_ALL = tuple(k for k in range(1, NUM_JOINTS) if k != 13)  # not the thumb metacarpal (palm-like)
_TIPS = {f: FINGER_JOINTS[f][2] for f in FINGERS}
_FOUR = ("thumb", "index", "middle", "ring")
KINDS: dict[str, KindSpec] = {
    "power": KindSpec("grasp", 0.3, "fist", 1.0, FINGERS, (0.0, 0.0), 0.7, _ALL),
    "precision": KindSpec(
        "grasp", 0.3, "grasp", 1.6, (*_FOUR, "pinky"), (0.015, 0.03), 0.7, tuple(_TIPS[f] for f in _FOUR)
    ),
    "pinch": KindSpec(
        "pinch",
        0.5,
        "pinch",
        2.0,
        ("thumb", "index", "middle"),
        (0.015, 0.03),
        0.8,
        tuple(_TIPS[f] for f in ("thumb", "index", "middle")),
    ),
    "lateral": KindSpec(  # thumb pad against the curled index/middle
        "pinch", 0.5, "fist", 1.0, FINGERS, (0.015, 0.03), 0.9, (_TIPS["thumb"], 2, 3, 5, 6)
    ),
}


@dataclass
class GraspSequence:
    """One synthesized grasp: the track (approach + hold), its kind and diagnostics."""

    track: PoseTrack
    kind: str
    stats: dict = field(default_factory=dict)


class _Grasper:
    """Per (hand, mesh) state shared by all candidates: SDF, skin segments, rest frames."""

    def __init__(self, hand, mesh: trimesh.Trimesh, shape: torch.Tensor) -> None:
        self.hand, self.mesh, self.shape = hand, mesh, shape
        self.sdf = MeshSDF.of(mesh)
        self.segs = SkinSegments.of(hand)
        with torch.no_grad():
            rest = hand.forward(torch.zeros(1, NUM_JOINTS, 3), None, shape[None])
        self.A0 = rest.frames[0, 0, :3, :3].double().numpy()
        self.rest_wrist = rest.keypoints[0, 0].double().numpy()
        self.lo = hand.limits[..., 0].double()
        self.hi = hand.limits[..., 1].double()
        self._palm_pt: dict[float, np.ndarray] = {}
        # palm + thumb metacarpal: what placement must keep outside (the fingers can still move)
        self.rigid = np.concatenate([self.segs.palm, self.segs.segment[13]])
        self.sampler = PlacementSampler(mesh)
        self._local: dict[str, np.ndarray] = {}

    def table_z(self, spec: KindSpec, offset: float, P, N, D) -> np.ndarray:
        """[K, 2] lowest skin z of the open (placement) and the closed (fist/close pose) hand with
        the palm over each candidate point P [K,3] (normal N, finger direction D)."""
        key = f"{spec.init_pose}{spec.init_scale}{spec.close_pose}{spec.close_scale}"
        if key not in self._local:
            zero = torch.zeros(3, dtype=torch.float64)
            eo = self.clamp(self.finger_euler(spec.init_pose, spec.init_scale))
            ec = self.clamp(self.finger_euler(spec.close_pose, spec.close_scale))
            poses = torch.stack([self.pose_of(eo, zero), self.pose_of(ec, zero)])
            V, _ = self.skin(poses, torch.zeros(2, 3))
            self._local[key] = V[:, ::3] - self.rest_wrist  # [2, V/3, 3] about the wrist
        L = self._local[key]
        if spec.palm_fraction not in self._palm_pt:
            self._palm_pt[spec.palm_fraction] = palm_point(
                self.hand, self.segs, self.shape, spec.palm_fraction
            )
        pp = self._palm_pt[spec.palm_fraction]
        out = np.empty((len(P), 2))
        for i in range(len(P)):
            R = wrist_rotation(N[i], D[i])
            rz = (R @ self.A0.T)[2]
            wz = P[i][2] + offset * N[i][2] - (R @ pp)[2]
            out[i] = (L @ rz).min(1) + wz
        return out

    # -- helpers -----------------------------------------------------------------------
    def skin(self, pose: torch.Tensor, trans: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """pose [B,16,3], trans [B,3] → vertices [B,V,3], keypoints [B,21,3] (float64 numpy)."""
        with torch.no_grad():
            out = self.hand.forward(pose.float(), trans.float(), self.shape, with_vertices=True)
        return out.vertices.double().numpy(), out.keypoints.double().numpy()

    def finger_euler(self, name: str, scale: float) -> torch.Tensor:
        e = named_euler(name).double() * scale
        if getattr(self.hand, "side", "right") == "left":
            e[:, :2] = -e[:, :2]
        return e

    def clamp(self, euler: torch.Tensor) -> torch.Tensor:
        return torch.maximum(torch.minimum(euler, self.hi), self.lo)

    def pose_of(self, euler: torch.Tensor, go: torch.Tensor) -> torch.Tensor:
        return self.hand.euler_to_pose(euler.float(), go.float()).float()

    # -- placement ---------------------------------------------------------------------
    def place(self, spec: KindSpec, point, normal, finger_dir, offset: float):
        """Initial pose [16,3], trans [3] with the palm over ``point``, outside the object."""
        R = wrist_rotation(normal, finger_dir)
        n = unit(normal)
        if spec.palm_fraction not in self._palm_pt:
            self._palm_pt[spec.palm_fraction] = palm_point(
                self.hand, self.segs, self.shape, spec.palm_fraction
            )
        wrist = np.asarray(point) + offset * n - R @ self._palm_pt[spec.palm_fraction]
        go = matrix_to_axis_angle(torch.as_tensor(R @ self.A0.T))
        euler = self.clamp(self.finger_euler(spec.init_pose, spec.init_scale))
        pose = self.pose_of(euler, go)
        backed = 0.0
        for _ in range(4):
            trans = torch.as_tensor(wrist - self.rest_wrist)
            V, _kp = self.skin(pose[None], trans[None])
            s = self.sdf.distance(V[0, self.rigid])
            if s.min() >= 2e-4:
                break
            step = 2e-4 - float(s.min())
            wrist = wrist + step * n
            backed += step
        return pose, torch.as_tensor(wrist - self.rest_wrist, dtype=torch.float32), backed

    def close(self, pose, trans, spec: KindSpec, steps: int = 24):
        """Close each of ``spec.close_fingers`` from the placement pose towards the closed pose
        until its skin first touches the object (SDF < 0.5 mm) or the table; the others stay."""
        go = pose[0].double()
        e0 = self.hand.pose_to_euler(pose).double()
        e1 = self.clamp(self.finger_euler(spec.close_pose, spec.close_scale))
        cs = torch.linspace(0.0, 1.0, steps, dtype=torch.float64)
        eulers = e0[None] + cs[:, None, None] * (e1 - e0)[None]  # [C, 15, 3]
        poses = torch.stack([self.pose_of(e, go) for e in eulers])
        V, _ = self.skin(poses, trans[None].expand(steps, 3))
        s = self.sdf.distance(V.reshape(-1, 3))
        s = s.reshape(steps, -1)
        euler = e0.clone()
        for f in spec.close_fingers:
            d = s[:, self.segs.finger[f]].min(1)  # [C]
            low = V[:, self.segs.finger[f], 2].min(1)  # [C] the table (z = floor) stops a finger too
            table = low < self.sampler.floor + 5e-4 if self.sampler.on_table else np.zeros(steps, bool)
            hit = np.flatnonzero((d < 5e-4) | table)
            c = max(int(hit[0]) - 1, 0) if len(hit) else steps - 1  # the last step still clear
            idx = [k - 1 for k in FINGER_JOINTS[f]]
            euler[idx] = eulers[c, idx]
        return self.pose_of(euler, go)

    # -- refinement --------------------------------------------------------------------
    def targets(self, V: np.ndarray, kp: np.ndarray, contacts: set[int], fixed: set[int]):
        """Keypoint targets [21,3] and confidences [21] for one round (see module docstring)."""
        s, _, n = self.sdf.closest(V)
        moves: dict[int, list[np.ndarray]] = {}
        for k, ids in self.segs.segment.items():
            j = ids[int(np.argmin(s[ids]))]
            if k in contacts:
                delta = (-CONTACT_DEPTH - s[j]) * n[j]
            elif s[j] < -PUSH_DEPTH:
                delta = (5e-4 - s[j]) * n[j]
            else:
                continue
            a, b = segment_keypoints(k)
            bone = kp[b] - kp[a]
            frac = float(np.clip(np.dot(V[j] - kp[a], bone) / max(float(bone @ bone), 1e-12), 0.0, 1.0))
            if a in fixed:
                moves.setdefault(b, []).append(delta / max(frac, 0.3))
            else:
                moves.setdefault(a, []).append(delta * (1.0 - frac))
                moves.setdefault(b, []).append(delta)
        target = kp.copy()
        conf = np.full(NUM_KEYPOINTS, 0.3)
        for j, ds in moves.items():
            target[j] = kp[j] + np.mean(ds, axis=0)
            conf[j] = 1.0
        return target, conf

    def couple(self, euler: torch.Tensor, contacts: set[int], weight: float = 0.5) -> torch.Tensor:
        """Natural DIP ≈ ⅔ PIP flexion on the fingers (not the thumb) whose DIP is no contact."""
        e = euler.clone()
        for f in ("index", "middle", "ring", "pinky"):
            _mcp, pip, dip = FINGER_JOINTS[f]
            if dip in contacts:
                continue
            e[dip - 1, 2] = (1 - weight) * e[dip - 1, 2] + weight * (2.0 / 3.0) * e[pip - 1, 2]
        return e

    def refine(self, pose, trans, contacts: set[int], rounds: int, fit_iterations: int = 2):
        fixed = set(PALM_KEYPOINTS)
        palm = list(PALM_KEYPOINTS)
        _V, kp = self.skin(pose[None], trans[None])
        palm_targets = kp[0, palm].copy()
        for r in range(rounds):
            V, kp = self.skin(pose[None], trans[None])
            target, conf = self.targets(V[0], kp[0], contacts, fixed)
            target[palm], conf[palm] = palm_targets, 1.0
            res = fit_pose(
                self.hand,
                torch.as_tensor(target, dtype=torch.float32)[None],
                confidence=torch.as_tensor(conf, dtype=torch.float32)[None],
                shape=self.shape,
                init_pose=pose[None],
                init_trans=trans[None],
                iterations=fit_iterations,
            )
            pose, trans = res.pose[0].float(), res.trans[0].float()
            euler = self.clamp(self.hand.pose_to_euler(pose).double())
            if r < rounds - 2:
                euler = self.couple(euler, contacts)
            pose = self.pose_of(euler, pose[0])
        return pose.detach(), trans.detach()

    def push_out(self, pose, trans, rounds: int = 5):
        """Open any finger segment whose skin is deeper than the penetration budget."""
        for _ in range(rounds):
            V, _ = self.skin(pose[None], trans[None])
            s = self.sdf.distance(V[0])
            if -s.min() * 1e3 <= 0.8 * MAX_PEN_MM:
                break
            pose, trans = self.refine(pose, trans, set(), rounds=1, fit_iterations=3)
        return pose, trans

    def below_table(self, V: np.ndarray) -> bool:
        """True when skin V [..., 3] reaches below the table (objects resting on z = 0)."""
        return bool(self.sampler.on_table and float(V[..., 2].min()) < self.sampler.floor - TABLE_TOL)

    def measure(self, V: np.ndarray, lim: float | None = None) -> dict:
        """Penetration, contact and opposition of one frame's skin V [V,3].

        ``opposition`` is the most negative dot product between the outward surface normals at
        the contacts of two touching parts (fingers or palm): a grasp can only resist gravity
        in every direction when some contacts press from opposite sides (< ``-OPPOSITION``).
        """
        s, _, n = self.sdf.closest(V)
        lim = (CONTACT_MM if lim is None else lim) * 1e-3
        fingers, normals = [], []
        for f in FINGERS:
            ids = self.segs.finger[f]
            j = ids[int(np.argmin(s[ids]))]
            if s[j] < lim:
                fingers.append(f)
                normals.append(n[j])
        j = self.segs.palm[int(np.argmin(s[self.segs.palm]))]
        palm = bool(s[j] < lim)
        if palm:
            normals.append(n[j])
        N = np.asarray(normals).reshape(-1, 3)
        opp = float((N @ N.T).min()) if len(N) > 1 else 1.0
        return {
            "max_penetration_mm": float(max(0.0, -s.min()) * 1e3),
            "contact_fingers": len(fingers),
            "contact_finger_names": fingers,
            "palm_contact": palm,
            "opposition": opp,
        }


def _candidate(g: _Grasper, kind: str, rng: np.random.Generator, rounds: int):
    """One refined grasp (pose [16,3], trans [3], approach normal [3], stats) or None."""
    spec = KINDS[kind]
    offset = float(rng.uniform(*spec.palm_offset))
    pl = g.sampler.choose(rng, kind, lambda P, N, D: g.table_z(spec, offset, P, N, D))
    if pl is None:
        return None, {"reject": "placement"}
    point, finger_dir = pl.point, pl.finger_dir
    # The normal at the nearest surface point (smoother than the face normal on coarse meshes).
    _s, _, n2 = g.sdf.closest(point[None] + 1e-3 * pl.normal[None])
    normal = unit(n2[0])
    pose, trans, backed = g.place(spec, point, normal, finger_dir, offset)
    if backed > 0.03:
        return None, {"reject": "palm"}
    pose = g.close(pose, trans, spec)
    V, _ = g.skin(pose[None], trans[None])
    pre = g.measure(V[0], lim=PRE_CONTACT_MM)  # cheap: before the refinement (most of the cost)
    if pre["contact_fingers"] < MIN_FINGERS or pre["opposition"] > -PRE_OPPOSITION:
        return None, {**pre, "reject": "precheck"}
    pose, trans = g.refine(pose, trans, set(spec.contacts), rounds)
    pose, trans = g.push_out(pose, trans)
    V, _ = g.skin(pose[None], trans[None])
    m = g.measure(V[0])
    m.update(
        point=point.tolist(),
        normal=normal.tolist(),
        palm_offset_mm=1e3 * offset,
        section_width_mm=1e3 * pl.width,
        placement_relaxed=pl.relaxed,
        pose=pose,
        trans=trans,
    )
    if m["max_penetration_mm"] > MAX_PEN_MM:
        return None, {**m, "reject": "penetration"}
    if g.below_table(V):
        return None, {**m, "reject": "table"}
    if m["contact_fingers"] < MIN_FINGERS:
        return None, {**m, "reject": "contact"}
    if m["opposition"] > -OPPOSITION:
        return None, {**m, "reject": "opposition"}
    return (pose, trans, normal), m


def synthesize_grasps(
    hand,
    mesh: trimesh.Trimesh,
    n: int,
    *,
    seed: int,
    kinds=None,
    frames: int = 40,
    fps: float = 30.0,
    object_id: str = "",
    accept=None,
    max_attempts: int | None = None,
    progress: bool = False,
    shape=None,
    rounds: int = 6,
    table: bool = False,
) -> list[GraspSequence]:
    """Up to ``n`` grasp sequences of ``mesh`` (object frame, z up, metres), deterministic in ``seed``.

    Kinds cycle through ``kinds`` (default :data:`DEFAULT_SCHEDULE`) attempt by attempt. Each
    candidate passing the geometric checks becomes a ``frames``-frame sequence
    (:func:`~gshoi.data.grasp_sequence.make_sequence`) and is passed to ``accept(track) -> dict``
    (e.g. :func:`sim.grasp_filter.six_direction_filter`); it is kept when the result's
    ``success`` is true. Stops after ``max_attempts`` candidates (default ``4 n``) and warns
    when fewer than ``n`` were kept. ``table=True`` treats z = 0 as a table for objects resting
    on it (no skin below it, fingers stop on it); the default is off because the MuJoCo check
    has no table and lying objects (capsule, banana, torus) are then only graspable around.
    """
    from tqdm import tqdm

    kinds = tuple(DEFAULT_SCHEDULE if kinds is None else kinds)
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise GshoiError(f"unknown grasp kind(s) {bad}; choose from {list(GRASP_KINDS)}")
    if n < 0:
        raise GshoiError(f"n must be >= 0, got {n}")
    max_attempts = 4 * n if max_attempts is None else int(max_attempts)
    shape_t = torch.zeros(hand.shape_dim) if shape is None else torch.as_tensor(shape, dtype=torch.float32)
    g = _Grasper(hand, mesh, shape_t.float())
    g.sampler.on_table = g.sampler.on_table and bool(table)
    kept: list[GraspSequence] = []
    counts: dict[str, int] = {}
    bar = tqdm(total=n, desc=f"grasps {object_id}", unit="grasp", disable=not progress)
    attempt = 0
    while len(kept) < n and attempt < max_attempts:
        kind = kinds[attempt % len(kinds)]
        rng = np.random.default_rng([int(seed), attempt, 0x6A5])
        attempt += 1
        t0 = time.perf_counter()
        cand, m = _candidate(g, kind, rng, rounds)
        if cand is None:
            counts[m["reject"]] = counts.get(m["reject"], 0) + 1
            log.debug(
                "attempt %d (%s) rejected: %s pen %.2f fingers %s",
                attempt,
                kind,
                m["reject"],
                m.get("max_penetration_mm", -1),
                m.get("contact_fingers"),
            )
            continue
        pose, trans, normal = cand
        m.pop("pose"), m.pop("trans")
        seq = make_sequence(g, pose, trans, normal, rng, frames=frames, fps=fps)
        if seq is None:
            counts["approach"] = counts.get("approach", 0) + 1
            continue
        seq_pose, seq_trans, seq_stats = seq
        V_all, _ = g.skin(seq_pose, seq_trans)
        if g.below_table(V_all):
            counts["table"] = counts.get("table", 0) + 1
            continue
        V_last, _ = g.skin(seq_pose[-1:], seq_trans[-1:])
        last = g.measure(V_last[0])
        if last["contact_fingers"] < MIN_FINGERS or last["max_penetration_mm"] > MAX_PEN_MM:
            counts["hold"] = counts.get("hold", 0) + 1
            continue
        keys = ("contact_fingers", "max_penetration_mm", "opposition")
        seq_stats["last_frame"] = {k: last[k] for k in keys}
        track = PoseTrack.from_pose(hand, seq_pose, seq_trans, shape_t, object_id=object_id, fps=float(fps))
        result = None
        if accept is not None:
            result = accept(track)
            if not bool(result.get("success", False)):
                counts["filter"] = counts.get("filter", 0) + 1
                continue
        stats = {
            **m,
            **seq_stats,
            "kind": kind,
            "attempts": attempt,
            "seed": int(seed),
            "filter": result,
            "time_s": time.perf_counter() - t0,
        }
        kept.append(GraspSequence(track=track, kind=kind, stats=stats))
        bar.update()
    bar.close()
    log.info(
        "grasps %s: kept %d of %d attempts (rejected: %s)",
        object_id or "object",
        len(kept),
        attempt,
        counts or "none",
    )
    if len(kept) < n:
        log.warning(
            "grasps %s: only %d of %d grasps after %d attempts (rejected: %s)",
            object_id or "object",
            len(kept),
            n,
            attempt,
            counts,
        )
    return kept


def track_penetration_mm(hand, mesh: trimesh.Trimesh, track: PoseTrack) -> np.ndarray:
    """[F] max skin penetration (mm) of every frame of ``track`` (independent of the synthesis state)."""
    sdf = MeshSDF.of(mesh)
    with torch.no_grad():
        out = hand.forward(
            track.pose, torch.as_tensor(track.trans), torch.as_tensor(track.shape), with_vertices=True
        )
    V = out.vertices.double().numpy()
    s = sdf.distance(V.reshape(-1, 3))
    return np.maximum(0.0, -s.reshape(V.shape[0], -1).min(1)) * 1e3


__all__ = ["GRASP_KINDS", "KINDS", "GraspSequence", "synthesize_grasps", "track_penetration_mm"]
