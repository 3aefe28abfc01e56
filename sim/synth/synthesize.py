"""Grasp sequences closed in MuJoCo: the benchmark's ground truth (docs/grasps.md).

Per attempt: a kind from the schedule, an antipodal pair of a width the kind takes
(:mod:`sim.synth.pairs`), a placed template (:mod:`sim.synth.place`, rejected early on the
hand hull), closing in MuJoCo with the object pinned (:mod:`sim.synth.close`), the
kind's contacts, the skin's penetration, the settle-then-test six-direction criterion
(:func:`sim.stability.six_direction_test`), then the sequence: approach with the pre-shape,
closing, a short hold, and a lift-and-move with the object free (:mod:`sim.synth.motion`),
kept when the object drifts less than ``max_drift_mm`` in the hand.
"""

from __future__ import annotations

import logging
import time
from collections import Counter

import numpy as np
import torch

from gshoi.data.grasps import GraspSequence
from gshoi.data.track import PHASES, PoseTrack
from gshoi.errors import GshoiError
from gshoi.geometry import axis_angle_to_matrix, matrix_to_axis_angle
from sim.config import SimConfig, load_config
from sim.scene import FrameState, _quat, build_scene
from sim.stability import six_direction_test
from sim.synth.close import close_hand, geom_parts
from sim.synth.collide import HullCollider
from sim.synth.motion import lift_and_move, min_jerk
from sim.synth.pairs import antipodal_pair_sets
from sim.synth.place import Placer
from sim.synth.templates import GRASP_KINDS, template

log = logging.getLogger(__name__)

#: Frames per phase at 30 fps: approach, close, hold, move (about 3 s).
PHASE_FRAMES = {"approach": 30, "close": 15, "hold": 10, "move": 35}
MAX_PEN_MM = 1.0
MAX_DRIFT_MM = 10.0
#: Attempt outcomes, from the earliest stage to acceptance.
OUTCOMES = ("no_pair", "place", "contacts", "penetration", "approach", "stability", "drift", "accepted")
PAIRS_PER_ATTEMPT = 4
#: Largest angle (deg) between a pair's axis and either inward normal: about 0.65 of the friction
#: cone of the scene's hand-object friction 0.8 (38.7 deg). 35 deg gave the wide cone (32 deg
#: sides) pairs, but its pads slid off them: 0 of 15 simulated accepted, bench all-family
#: acceptance 0.28 -> 0.24.
PAIR_CONE_DEG = 25.0
PLACEMENTS_PER_PAIR = 3
CANDIDATES_PER_ATTEMPT = 6
#: Antipodal kinds draw pairs with weight exp(-d / COM_SCALE), d the distance (m) of the pair's
#: axis from the object's centre of mass: two pads cannot resist a torque about their own axis
#: (a pinch on a mug's rim spins the mug out in the settle), so the axis should pass near it.
COM_SCALE = 0.01
#: Approach directions tried in turn: the palm normal plus this much of "down" (the hand comes
#: from above), normalised.
APPROACH_LIFTS = (0.0, 0.6, 1.7, 6.0)


def check_hand(hand, shape: torch.Tensor) -> None:
    """The placement assumes ``forward(pose, trans)`` puts the wrist at ``trans``: check it."""
    with torch.no_grad():
        j0 = hand.forward(torch.zeros(1, 16, 3), None, shape[None].float()).keypoints[0, 0]
    if float(j0.abs().max()) > 1e-5:
        raise GshoiError(
            f"grasp synthesis needs a hand whose rest wrist is at its origin; this one is at {j0.tolist()}"
        )


def _line_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[N] distance of point x [3] from the lines through a [N, 3] and b [N, 3]."""
    u = b - a
    u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    r = x[None] - a
    return np.linalg.norm(r - np.einsum("ij,ij->i", r, u)[:, None] * u, axis=1)


def _state(euler, go, trans) -> FrameState:
    """The scene's frame input for a pose (no skin: the scene checks run on the hull)."""
    R = axis_angle_to_matrix(torch.as_tensor(go, dtype=torch.float64)[None])[0].numpy()
    return FrameState(np.asarray(trans, np.float64), _quat(R), np.asarray(euler, np.float64), None)


class SimGrasper:
    """Per (hand, object) state: the scene, pairs, placer and collider, shared by all attempts."""

    def __init__(self, hand, mesh, *, shape=None, config: SimConfig | None = None, asset=None, seed: int = 0):
        from sim.objects import load_object

        self.hand = hand
        self.cfg = load_config() if config is None else config
        self.shape = (
            torch.zeros(hand.shape_dim, dtype=torch.float64)
            if shape is None
            else torch.as_tensor(shape).double()
        )
        check_hand(hand, self.shape)
        asset = load_object(mesh, self.cfg.object) if asset is None else asset
        self.scene = build_scene(hand, asset, self.shape.numpy(), self.cfg)
        self.parts = geom_parts(self.scene)
        self.collide = HullCollider(self.scene)
        self.placer = Placer(hand, mesh, self.shape, self.collide)
        self.pairs = antipodal_pair_sets(mesh, 1500, seed=seed, cone_deg=PAIR_CONE_DEG)
        self.sdf = self.placer.sdf
        com = np.asarray(mesh.center_mass, np.float64)
        self._com_offset = {sec: _line_distance(com, p.p1, p.p2) for sec, p in self.pairs.items()}

    def pose(self, euler, go) -> torch.Tensor:
        return self.hand.euler_to_pose(
            torch.as_tensor(euler, dtype=torch.float64), torch.as_tensor(go).double()
        )

    def skin_penetration_mm(self, euler, go, trans) -> float:
        with torch.no_grad():
            out = self.hand.forward(
                self.pose(euler, go)[None],
                torch.as_tensor(trans).double()[None],
                self.shape,
                with_vertices=True,
            )
        return float(max(0.0, -self.sdf.distance(out.vertices[0].numpy()).min()) * 1e3)

    def attempt(
        self,
        kind: str,
        rng: np.random.Generator,
        *,
        fps: float = 30.0,
        pairs_per_attempt: int = PAIRS_PER_ATTEMPT,
        placements_per_pair: int = PLACEMENTS_PER_PAIR,
        candidates: int = CANDIDATES_PER_ATTEMPT,
    ) -> tuple[GraspSequence | None, str, dict]:
        """One attempt: (sequence or None, outcome, stats).

        Up to ``pairs_per_attempt`` pairs of the kind's width, up to ``placements_per_pair``
        hull-clear placements each, at most ``candidates`` of them closed and tested; the first
        accepted one is returned, otherwise the outcome of the candidate that got furthest
        (:data:`OUTCOMES` order). ``stats['candidates']`` counts the closings.
        """
        t = template(kind)
        pairs = self.pairs[t.section]
        w = pairs.width
        sel = np.flatnonzero((w >= t.width[0]) & (w <= t.width[1]))
        if not len(sel):
            return None, "no_pair", {}
        best: tuple[str, dict] = ("place", {})
        reasons: list[str] = []
        tried = 0
        wt = None
        if t.mode == "antipodal":  # pairs whose axis passes near the centre of mass first
            wt = np.exp(-self._com_offset[t.section][sel] / COM_SCALE)
            wt = wt / wt.sum()
        for i in rng.choice(sel, size=min(pairs_per_attempt, len(sel)), replace=False, p=wt):
            if tried >= candidates:
                break
            pls = self.placer.place_all(t, pairs, int(i), rng, limit=placements_per_pair)
            if not pls:
                reasons.append(self.placer.last_reject)
            for pl in pls[: candidates - tried]:
                tried += 1
                seq, outcome, stats = self._candidate(t, pl, rng, fps)
                stats["candidates"] = tried
                if seq is not None:
                    return seq, outcome, stats
                if OUTCOMES.index(outcome) >= OUTCOMES.index(best[0]):
                    best = (outcome, stats)
        if best[0] == "place":
            return None, "place", {"reason": "; ".join(reasons)}
        best[1]["candidates"] = tried
        return None, best[0], best[1]

    def _candidate(self, t, pl, rng, fps) -> tuple[GraspSequence | None, str, dict]:
        """Close, check and move one placement: (sequence or None, outcome, stats)."""
        kind = t.kind
        st = _state(pl.euler_pre, pl.global_orient, pl.trans)
        cl = close_hand(self.scene, st, t, pl, self.parts)
        need = set(t.needs)
        fingers = cl.parts - {"palm", "thumb"}
        if not need <= cl.parts or len(cl.parts) < t.min_contacts or (t.mode == "wrap" and len(fingers) < 2):
            return None, "contacts", {**pl.stats, "parts": sorted(cl.parts)}
        go, trans = pl.global_orient.numpy(), pl.trans.numpy()
        pen = self.skin_penetration_mm(cl.q, go, trans)
        if pen > MAX_PEN_MM:
            return None, "penetration", {**pl.stats, "pen_mm": pen}
        static = self._approach(pl, cl.q, go, trans, rng)
        if static is None:
            return None, "approach", {**pl.stats}
        gs = _state(cl.q, go, trans)
        six = six_direction_test(self.scene, gs, min_rate=1.0)
        settle_mm = (six.get("settle") or {}).get("settle_disp_mm")
        if six["success_6dir"] < 1.0:
            return (
                None,
                "stability",
                {
                    **pl.stats,
                    "parts": sorted(cl.parts),
                    "success_6dir": six["success_6dir"],
                    "settle_disp_mm": settle_mm,
                    "failed": [k for k, r in six.get("directions", {}).items() if not r.get("success")],
                },
            )
        F = PHASE_FRAMES
        mv = lift_and_move(self.scene, gs, rng, frames=F["move"], fps=fps)
        if not mv["finite"] or mv["drift_mm"] > MAX_DRIFT_MM:
            return None, "drift", {**pl.stats, "drift_mm": mv["drift_mm"]}
        seq = self._sequence(pl, static, cl.q, go, trans, mv, fps)
        stats = {
            **pl.stats,
            "parts": sorted(cl.parts),
            "max_penetration_mm": pen,
            "settle_disp_mm": settle_mm,
            "drift_mm": mv["drift_mm"],
            "lift_mm": mv["lift_mm"],
            "rot_deg": mv["rot_deg"],
        }
        return GraspSequence(seq, kind, stats), "accepted", stats

    def _approach(self, pl, q, go, trans, rng):
        """The static frames (approach, closing, hold): (euler [N,15,3], orient [N,3], trans [N,3]),
        or None when every approach direction's hull meets the object or the table."""
        F = PHASE_FRAMES
        pre = pl.euler_pre.numpy()
        A, C, H = F["approach"], F["close"], F["hold"]
        back = rng.uniform(0.06, 0.10)
        u = min_jerk(np.arange(A) / (A - 1))
        appr_e = (0.5 + 0.5 * u)[:, None, None] * pre[None]
        uc = min_jerk(np.arange(1, C + 1) / C)
        close_e = pre[None] + uc[:, None, None] * (q - pre)[None]
        E = np.concatenate([appr_e, close_e, np.repeat(q[None], H, 0)])
        n_static = A + C + H
        Go = np.repeat(go[None], n_static, 0)
        # The wrist comes in along the palm normal or, where that passes under the table or
        # through the object (a hand low beside a lying banana), tilted up towards the vertical.
        n = np.asarray(pl.palm_normal, np.float64)
        for lift in APPROACH_LIFTS:
            d = n - lift * np.array([0.0, 0.0, 1.0])  # the hand backs off along -d
            d /= np.linalg.norm(d)
            appr_t = trans[None] - (1 - u)[:, None] * back * d[None]
            Tr = np.concatenate([appr_t, np.repeat(trans[None], C + H, 0)])
            pen, low = self.collide(E[: A + C - 1], Go[: A + C - 1], Tr[: A + C - 1])
            if pen.max() <= 2e-3 and low.min() >= -2e-3:  # the hull is fatter than the skin at contact
                break
        else:
            return None
        return E, Go, Tr

    def _sequence(self, pl, static, q, go, trans, mv, fps) -> PoseTrack:
        F = PHASE_FRAMES
        E, Go, Tr = static
        n_static = len(E)
        # Move: object O_f = M_f S_0^-1 S_f (world), hand H_f = S_f^-1 S_0 G (object frame).
        S_R, S_t, M_R, M_t = mv["sim_R"], mv["sim_t"], mv["move_R"], mv["move_t"]
        rel_R = np.einsum("ji,fjk->fik", S_R[0], S_R)  # S_0^-1 S_f
        rel_t = np.einsum("ji,fj->fi", S_R[0], S_t - S_t[0])
        O_R = M_R @ rel_R
        O_t = np.einsum("fij,fj->fi", M_R, rel_t) + M_t
        G_R = axis_angle_to_matrix(torch.as_tensor(go)[None])[0].numpy()
        inv_R = np.transpose(rel_R, (0, 2, 1))  # (S_0^-1 S_f)^-1 = S_f^-1 S_0
        H_R = inv_R @ G_R
        H_t = np.einsum("fij,fj->fi", inv_R, trans[None] - rel_t)
        go_all = np.concatenate([Go, matrix_to_axis_angle(torch.as_tensor(H_R)).numpy()])
        tr_all = np.concatenate([Tr, H_t])
        e_all = np.concatenate([E, np.repeat(q[None], F["move"], 0)])
        obj_rot = np.concatenate(
            [np.zeros((n_static, 3)), matrix_to_axis_angle(torch.as_tensor(O_R)).numpy()]
        )
        obj_t = np.concatenate([np.zeros((n_static, 3)), O_t])
        phase = np.concatenate([np.full(n, PHASES.index(p), np.int8) for p, n in F.items()])
        pose = self.hand.euler_to_pose(torch.as_tensor(e_all), torch.as_tensor(go_all))
        return PoseTrack.from_pose(
            self.hand,
            pose.float(),
            torch.as_tensor(tr_all, dtype=torch.float32),
            self.shape.float(),
            fps=fps,
            object_rot=obj_rot.astype(np.float32),
            object_trans=obj_t.astype(np.float32),
            phase=phase,
        )


def synthesize_sim_grasps(
    hand,
    mesh,
    n: int,
    *,
    seed: int,
    kinds=None,
    fps: float = 30.0,
    object_id: str = "",
    max_attempts: int | None = None,
    config: SimConfig | None = None,
    asset=None,
    shape=None,
    progress: bool = False,
    **_ignored,
) -> list[GraspSequence]:
    """Up to ``n`` accepted sequences of ``mesh``, the attempts cycling through ``kinds``.

    A kind the object has no pair for (``no_pair``: no pair of its width, which no seed changes)
    leaves the rotation after its first attempt, which does not count towards ``max_attempts``
    (default 6 n): a can is never pinched, and its attempts go to the kinds it affords.
    """
    from tqdm import tqdm

    kinds = tuple(kinds or GRASP_KINDS)
    for k in kinds:
        template(k)
    g = SimGrasper(hand, mesh, shape=shape, config=config, asset=asset, seed=seed)
    max_attempts = 6 * n if max_attempts is None else max_attempts
    out: list[GraspSequence] = []
    outcomes: Counter = Counter()
    t0 = time.perf_counter()
    bar = tqdm(total=n, desc=f"grasps {object_id}", disable=not progress)
    active = list(kinds)
    a = spent = 0  # attempts made; of them, those that count (not no_pair)
    while spent < max_attempts and len(out) < n and active:
        kind = active[spent % len(active)]
        ta = time.perf_counter()
        seq, outcome, stats = g.attempt(kind, np.random.default_rng([seed, a]), fps=fps)
        outcomes[f"{kind}:{outcome}"] += 1
        log.debug("%s attempt %d (%s): %s %s", object_id, a, kind, outcome, stats)
        a += 1
        if outcome == "no_pair":
            active.remove(kind)  # the next kind takes its place in the rotation
        else:
            spent += 1
        if seq is not None:
            seq.track.object_id = object_id
            seq.stats.update(attempt=a - 1, attempts=a, time_s=time.perf_counter() - ta)
            out.append(seq)
            bar.update()
    bar.close()
    if len(out) < n:
        log.warning(
            "%s: %d of %d grasps after %d attempts (%s)",
            object_id or "object",
            len(out),
            n,
            max_attempts,
            dict(outcomes),
        )
    for s in out:
        s.stats["outcomes"] = dict(outcomes)
        s.stats["total_time_s"] = time.perf_counter() - t0
    return out
