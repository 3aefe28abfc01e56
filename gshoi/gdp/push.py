"""The hand push after GDP (issue 15; beyond the paper): move the whole hand out of the object.

GDP re-bends finger flexion only, so it cannot touch the penetration of the palm and the thumb
base, which is where ~80 % of the penetration depth left after GDP sits on the benchmark
(``bench/pd_parts.py``, docs/denoise.md). A small translation of the hand per frame removes
most of it:

* the tested skin is the hand Gaussians whose largest skinning weight is on one of the
  :attr:`PushConfig.parts` joints (all 16 by default: a finger GDP stopped at skeleton contact
  can still have skin inside), posed by linear blend skinning as the evaluation does;
* a point's signed distance to the object is read from the object's surfels: the mean over its
  ``neighbours`` nearest surfels of ``n_k · (p − c_k)`` (positive outside). Only points whose
  nearest surfel is within ``near_mm`` and whose neighbours' normals agree (not a thin wall or a
  sharp edge, where both sides' surfels mix) are tested;
* a translation δ_f moves every point of frame f by δ_f, so a point inside asks for
  ``n̄ · δ_f ≥ margin − s``. Over the whole track the push solves

      min_δ  Σ_f mean_{i inside at f} (n̄_i · δ_f − b_i)²  +  acc ‖D₂ δ‖²  +  vel ‖D₁ δ‖²
             +  tether Σ_f ‖δ_f‖²

  (D_k the k-th frame difference), a banded least-squares problem in 3F unknowns solved
  exactly, then re-linearised with the points inside at the new δ (``iterations`` times). The
  smoothness spreads a push over neighbouring frames (a per-frame push jitters); the tether
  brings δ back to zero where no frame needs it;
* ``margin_mm`` is 1.5 because fitted surfel centres sit 0.7–1.7 mm (median) inside the mesh
  they were fitted to, so a surfel distance of 0 is still inside the surface;
* no frame moves farther than ``cap_mm``, and a frame whose summed depth the push made larger
  (surfaces that face each other: an enclosing grasp, a handle) is held at δ = 0 from then on
  (and undone outright if that happens at the last solve), so no frame ends deeper than it began.

Only the translation changes; the pose (every joint angle) comes back bit for bit. The defaults
were chosen on the benchmark's validation split (docs/denoise.md has the sweep).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor

from gshoi.errors import GshoiError, ShapeError
from gshoi.gdp.skin import joint_transforms, skin_points
from gshoi.hand.topology import MANO_JOINT_NAMES

__all__ = ["PushConfig", "push_out", "surfel_sdf"]

log = logging.getLogger(__name__)
_INWARD = 0.35  # below this share of outward-facing surfels the normals are taken as inward
_HOLD = 1e3  # tether of a held frame (against ~1 for a frame's mean residual): δ stays ~0
_TOL = 1e-6  # m of summed depth: a frame deeper than this after the push counts as made worse


@dataclass
class PushConfig:
    """Settings of the hand push (module docstring); distances in mm, weights dimensionless.

    parts: MANO joint names whose skin is tested (``gshoi.hand.topology.MANO_JOINT_NAMES``).
    neighbours: surfels averaged for a point's signed distance.
    near_mm: points farther than this from every surfel are not tested.
    margin_mm: a point counts as inside below this surfel distance (see the module docstring).
    cap_mm: largest translation of any frame.
    smooth_acc: weight of δ's second frame difference (what the jitter metric reads), against a
        frame's mean squared residual.
    smooth_vel: weight of δ's first frame difference; at least 2·sqrt(smooth_acc · tether)
        keeps the push from ringing (no lobe of the opposite sign next to a push).
    tether: weight of δ itself (pulls frames that need no push back to zero).
    iterations: re-linearisations (inside sets rebuilt at the new δ).
    """

    parts: tuple[str, ...] = MANO_JOINT_NAMES
    neighbours: int = 4
    near_mm: float = 10.0
    margin_mm: float = 1.5
    cap_mm: float = 5.0
    smooth_acc: float = 4.0
    smooth_vel: float = 1.0
    tether: float = 0.05
    iterations: int = 4

    def __post_init__(self) -> None:
        self.parts = tuple(self.parts)
        unknown = [p for p in self.parts if p not in MANO_JOINT_NAMES]
        if not self.parts or unknown:
            raise GshoiError(
                f"PushConfig.parts must be MANO joint names from {MANO_JOINT_NAMES}, got {self.parts!r}"
            )
        for name in ("near_mm", "cap_mm", "tether"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise GshoiError(f"PushConfig.{name} must be a positive number, got {v!r}")
        for name in ("margin_mm", "smooth_acc", "smooth_vel"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise GshoiError(f"PushConfig.{name} must be a number >= 0, got {v!r}")
        for name in ("neighbours", "iterations"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise GshoiError(f"PushConfig.{name} must be a positive integer, got {v!r}")

    @property
    def joint_ids(self) -> list[int]:
        return [MANO_JOINT_NAMES.index(p) for p in self.parts]


def surfel_sdf(
    points: np.ndarray,  # [P, 3]
    tree,  # scipy cKDTree over the surfel centres
    centres: np.ndarray,  # [N, 3]
    normals: np.ndarray,  # [N, 3] unit, outward
    *,
    neighbours: int,
    near: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Signed distance (m, positive outside) of points to a surfel cloud, the mean normal there,
    and whether the point can be tested (near enough, its neighbours' normals agreeing)
    → (s [P], n̄ [P, 3] unit, testable [P] bool)."""
    k = min(neighbours, len(centres))
    dist, idx = tree.query(points, k=k)
    dist, idx = dist.reshape(len(points), k), idx.reshape(len(points), k)
    nk = normals[idx]  # [P, k, 3]
    s = np.einsum("pkc,pkc->pk", nk, points[:, None] - centres[idx]).mean(1)
    nbar = nk.mean(1)
    nbar /= np.linalg.norm(nbar, axis=1, keepdims=True) + 1e-12
    # A neighbour facing away from the others: a thin wall or an edge, where the surfels of both
    # sides mix and the sign cannot be trusted; such a point is not tested.
    agree = np.einsum("pkc,pc->pk", nk, nbar).min(1) > 0.0
    return s, nbar, (dist[:, 0] < near) & agree


def _solve(H: np.ndarray, g: np.ndarray, acc: float, vel: float, tether: np.ndarray) -> np.ndarray:
    """argmin_δ Σ_f (δ_fᵀ H_f δ_f − 2 g_fᵀ δ_f + tether_f ‖δ_f‖²) + acc ‖D₂ δ‖² + vel ‖D₁ δ‖²
    for H [F, 3, 3], g [F, 3], tether [F], D_k the k-th frame difference → δ [F, 3] (banded
    normal equations, solved exactly)."""
    from scipy.sparse import block_diag, diags, identity, kron
    from scipy.sparse.linalg import spsolve

    F = len(H)
    A = block_diag(list(H + tether[:, None, None] * np.eye(3)), format="csc")
    for k, w in ((1, vel), (2, acc)):
        if F > k and w > 0:
            coef = (-1.0, 1.0) if k == 1 else (1.0, -2.0, 1.0)
            D = diags([c * np.ones(F - k) for c in coef], list(range(k + 1)), shape=(F - k, F))
            A = A + w * kron(D.T @ D, identity(3), format="csc")
    return np.asarray(spsolve(A.tocsc(), g.reshape(-1))).reshape(F, 3)


def push_out(
    hand_gaussians,
    pose: Tensor,  # [F, 16, 3] axis-angle
    trans: Tensor,  # [F, 3]
    shape: Tensor,  # [S]
    gaussians,  # object Gaussians [N] (means, normals), in the hand's frame
    *,
    config: PushConfig | None = None,
) -> tuple[Tensor, dict]:
    """Translate the hand so the skin of ``config.parts`` leaves the object (module docstring)
    → (trans [F, 3] in the input dtype, stats). The pose is not changed."""
    from scipy.spatial import cKDTree

    cfg = config or PushConfig()
    F = int(pose.shape[0])
    for name, t, want in (("pose", pose, (F, 16, 3)), ("trans", trans, (F, 3))):
        if tuple(t.shape) != want:
            raise ShapeError(f"push_out: {name} must be {list(want)}, got {list(t.shape)}")
        if not bool(torch.isfinite(t).all()):
            raise GshoiError(f"push_out: {name} has NaN or inf values; clean the track first")
    t0 = time.perf_counter()
    centres = gaussians.means.detach().double().cpu().numpy().reshape(-1, 3)
    normals = gaussians.normals.detach().double().cpu().numpy().reshape(-1, 3)
    if len(centres) == 0:
        raise GshoiError("push_out: the object has no Gaussians")
    # Outward normals are assumed. On closed objects nearly all surfels face away from the
    # centroid (the benchmark's: 0.78–1.0), thin-walled vessels about half (cups, mugs, wine
    # glasses: 0.49–0.56); far fewer means normals that point inward, and a push would go in.
    facing = np.einsum("nc,nc->n", normals, centres - centres.mean(0))
    facing = facing[np.abs(facing) > 1e-4 * float(np.ptp(centres, axis=0).max())]  # not edge-on
    outward = float((facing > 0).mean()) if len(facing) else 1.0  # a flat patch: no evidence
    if outward < _INWARD:
        log.warning(
            "push_out: only %.0f %% of the object's surfel normals face outward; the hand push needs "
            "outward normals (flip them, e.g. negate the PLY's rotation column 2) and was skipped",
            100 * outward,
        )
        return trans.clone(), {
            "frames": F, "skipped": "normals point inward", "outward_share": round(outward, 3),
            "frames_pushed": 0, "frames_held": 0, "time_s": time.perf_counter() - t0, "config": asdict(cfg),
        }  # fmt: skip
    tree = cKDTree(centres)
    owner = hand_gaussians.weights.argmax(1).cpu().numpy()
    sel = torch.as_tensor(np.nonzero(np.isin(owner, cfg.joint_ids))[0])
    with torch.no_grad():
        canon = hand_gaussians.canonical(shape.detach().float()).means.reshape(-1, 3).double()[sel]
    weights = hand_gaussians.weights.double()[sel]
    t64 = trans.detach().double()
    T = joint_transforms(hand_gaussians.hand, pose.detach().double(), t64, shape.detach().double())
    P0 = skin_points(T, canon, weights).numpy()  # [F, n, 3]
    n = P0.shape[1]
    # Points never within near + cap of the object cannot be reached by any allowed push.
    d0 = tree.query(P0.reshape(-1, 3), distance_upper_bound=1e-3 * (cfg.near_mm + cfg.cap_mm))[0]
    keep = np.isfinite(d0).reshape(F, n)
    frames, cols = np.nonzero(keep)
    pts = P0[frames, cols]  # [Q, 3]
    margin, cap = 1e-3 * cfg.margin_mm, 1e-3 * cfg.cap_mm

    def probe(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """At translations δ [F, 3]: s [Q], n̄ [Q, 3], inside [Q] and each frame's depth [F] (m)."""
        s, nbar, near = surfel_sdf(
            pts + delta[frames], tree, centres, normals, neighbours=cfg.neighbours, near=1e-3 * cfg.near_mm
        )
        act = near & (s < margin)
        return s, nbar, act, np.bincount(frames[act], weights=margin - s[act], minlength=F)

    delta = np.zeros((F, 3))
    s, nbar, act, depth0 = probe(delta)
    depth = depth0
    blocked = np.zeros(F, dtype=bool)  # frames a push made deeper: held at δ = 0
    for _ in range(cfg.iterations):
        act_free = act & ~blocked[frames]
        if not act_free.any():
            break
        # residual of point i: n̄ᵀδ_f − b_i with b_i = margin − s_i + n̄ᵀδ_cur (linearised at δ_cur)
        fa, na = frames[act_free], nbar[act_free]
        b = margin - s[act_free] + np.einsum("pc,pc->p", na, delta[fa])
        count = np.bincount(fa, minlength=F).astype(np.float64)
        w = 1.0 / np.maximum(count[fa], 1.0)  # each frame's residuals count as their mean
        H = np.zeros((F, 3, 3))
        np.add.at(H, fa, w[:, None, None] * na[:, :, None] * na[:, None, :])
        g = np.zeros((F, 3))
        np.add.at(g, fa, (w * b)[:, None] * na)
        delta = _solve(H, g, cfg.smooth_acc, cfg.smooth_vel, np.where(blocked, _HOLD, cfg.tether))
        norm = np.linalg.norm(delta, axis=1, keepdims=True)
        delta *= np.minimum(1.0, cap / np.maximum(norm, 1e-15))
        s, nbar, act, depth = probe(delta)
        # Where surfaces face each other (an enclosing grasp, a thin wall) leaving one can press
        # into the other: a frame that ends deeper than it started is held still from now on.
        blocked |= depth > depth0 + _TOL
    worse = depth > depth0 + _TOL  # only after the last solve: undone outright
    if worse.any():
        delta[worse] = 0.0
        s, nbar, act, depth = probe(delta)
    mag = 1e3 * np.linalg.norm(delta, axis=1)
    stats = {
        "frames": F,
        "points": int(n),
        # summed depth (mm) of the inside points by the surfel distance, before / after the push
        "depth_mm_before": round(1e3 * float(depth0.sum()), 3),
        "depth_mm_after": round(1e3 * float(depth.sum()), 3),
        "outward_share": round(outward, 3),
        "frames_pushed": int((mag > 1e-3).sum()),
        "frames_held": int(blocked.sum()),
        "push_mm_mean": round(float(mag.mean()), 3) if F else 0.0,
        "push_mm_max": round(float(mag.max()), 3) if F else 0.0,
        "time_s": time.perf_counter() - t0,
        "config": asdict(cfg),
    }
    out = (t64 + torch.as_tensor(delta)).to(trans.dtype)
    return out, stats
