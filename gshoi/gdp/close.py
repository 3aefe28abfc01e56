"""Contact closing after GDP (issue 15, item 6; beyond the paper).

GDP re-bends a penetrating finger until its *skeleton* meets the object (PeneDepth of the bone
cameras), and the pose fit leaves other fingers hovering; either way the *skin* can end a few
millimetres short of the surface, and a grasp whose fingers do not touch does not hold. Closing
curls those fingers back onto the surface when the denoised contact estimate says they touch:

* the skin of a finger is the hand Gaussians whose largest skinning weight is on one of its
  three joints (:class:`gshoi.gaussians.hand.HandGaussians`, posed by linear blend skinning as
  the evaluation does);
* a point's distance to the object is its signed surfel distance (:func:`gshoi.gdp.push.surfel_sdf`,
  negative inside; the unsigned distance to the nearest surfel centre where the surfels cannot
  tell, far off or on a thin wall); the first version used that unsigned distance everywhere
  (``distance="centre"``), blind to skin already inside: after the hand push it cost 0.24 mm
  of PD where the signed one costs 0.06 (docs/denoise.md);
* **want** (frame, finger): in the estimate (the denoiser's fitted track before GDP) the
  finger's skin comes within ``want_mm`` of the object;
* **candidate**: the finger wants contact and its skin now ends within ``reach_mm`` of the
  object, but not within ``contact_mm``;
* **closing**: the finger's three flexion angles rise together in steps of ``delta_z`` (never
  past the hand's limits) while the skin's gap shrinks; it stops at contact (gap ≤
  ``contact_mm``), and a step that widens the gap is undone. No point of the finger travels more
  than ``reach_mm``, so a finger never sweeps far.

Only the flexion (z) angles of closed fingers change; every other joint is kept bit for bit.
Tried first and dropped: the same walk stopped by GDP's bone cameras (the skeleton): of 596
candidate fingers on the benchmark's test tracks, 559 could not take one 0.01 rad step before a
bone camera fired, because GDP had already stopped them at skeleton contact.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor

from gshoi.errors import GshoiError, ShapeError
from gshoi.gdp.cameras import FINGER_JOINT_IDS
from gshoi.gdp.push import surfel_sdf
from gshoi.gdp.skin import joint_transforms, skin_points

__all__ = ["CloseConfig", "close_contacts"]

_CHUNK = 8  # flexion steps evaluated per batch


@dataclass
class CloseConfig:
    """Settings of contact closing (module docstring); distances in mm, the step in rad.

    want_mm: the estimate's finger skin within this of the object → it should touch (the
        benchmark's contact threshold).
    reach_mm: only a finger whose skin ends within this of the object is closed, and none of
        its points travels farther than this.
    contact_mm: a finger whose skin is this close to the object touches it.
    delta_z: flexion step of each of the finger's three joints.
    max_steps: steps per finger at most.
    distance: "signed" (the surfel distance of :func:`gshoi.gdp.push.surfel_sdf`, negative
        inside, so a finger whose skin went in stops) or "centre" (the unsigned distance to the
        nearest surfel centre, the first version: blind to skin that is already inside).
    """

    want_mm: float = 4.0
    reach_mm: float = 5.0
    contact_mm: float = 1.5
    delta_z: float = 0.01
    max_steps: int = 40
    distance: str = "signed"

    def __post_init__(self) -> None:
        for name in ("want_mm", "reach_mm", "contact_mm", "delta_z"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise GshoiError(f"CloseConfig.{name} must be a positive number, got {v!r}")
        if self.delta_z > 0.2:
            raise GshoiError(f"CloseConfig.delta_z must be at most 0.2 rad, got {self.delta_z}")
        if self.contact_mm >= self.reach_mm:
            raise GshoiError(
                f"CloseConfig.contact_mm ({self.contact_mm}) must be below reach_mm ({self.reach_mm})"
            )
        if self.distance not in ("signed", "centre"):
            raise GshoiError(f"CloseConfig.distance must be 'signed' or 'centre', got {self.distance!r}")
        if not (isinstance(self.max_steps, int) and self.max_steps >= 1):
            raise GshoiError(f"CloseConfig.max_steps must be a positive integer, got {self.max_steps!r}")


def close_contacts(
    hand_gaussians,
    pose: Tensor,  # [F, 16, 3] axis-angle (after GDP)
    trans: Tensor,  # [F, 3]
    shape: Tensor,  # [S]
    gaussians,  # object Gaussians [N]
    estimate_pose: Tensor,  # [F, 16, 3] the contact estimate (the fitted track before GDP)
    estimate_trans: Tensor,  # [F, 3]
    *,
    config: CloseConfig | None = None,
) -> tuple[Tensor, dict]:
    """Close the fingers that should touch and end just short of the object (module docstring)
    → (pose [F, 16, 3] in the input dtype, stats)."""
    from scipy.spatial import cKDTree

    cfg = config or CloseConfig()
    F = int(pose.shape[0])
    for name, t, want in (("pose", pose, (F, 16, 3)), ("trans", trans, (F, 3)),
                          ("estimate_pose", estimate_pose, (F, 16, 3)),
                          ("estimate_trans", estimate_trans, (F, 3))):  # fmt: skip
        if tuple(t.shape) != want:
            raise ShapeError(f"close_contacts: {name} must be {list(want)}, got {list(t.shape)}")
    t0 = time.perf_counter()
    hand = hand_gaussians.hand
    centres = gaussians.means.detach().double().cpu().numpy().reshape(-1, 3)
    normals = gaussians.normals.detach().double().cpu().numpy().reshape(-1, 3)
    tree = cKDTree(centres)

    def gap_of(pts: np.ndarray) -> np.ndarray:  # [..., 3] → [...] signed gap (m) of each point
        flat = pts.reshape(-1, 3)
        if cfg.distance == "centre":
            return tree.query(flat)[0].reshape(pts.shape[:-1])
        s, _, ok = surfel_sdf(flat, tree, centres, normals, neighbours=4, near=1e-3 * (cfg.reach_mm + 5.0))
        if not ok.all():  # untestable points (far, or on a thin wall): their unsigned distance
            s[~ok] = tree.query(flat[~ok])[0]
        return s.reshape(pts.shape[:-1])

    owner = hand_gaussians.weights.argmax(1).cpu().numpy()
    members = [torch.as_tensor(np.nonzero(np.isin(owner, FINGER_JOINT_IDS[l]))[0]) for l in range(5)]
    p64, t64, s64 = pose.detach().double(), trans.detach().double(), shape.detach().double()
    with torch.no_grad():
        canon_all = hand_gaussians.canonical(shape.detach().float()).means.reshape(-1, 3).double()
    canon = [canon_all[m] for m in members]
    weights = [hand_gaussians.weights.double()[m] for m in members]

    def gaps(T: Tensor) -> np.ndarray:  # [F, 5] skin-to-object gap (m) of each finger
        out = np.empty((F, 5))
        for l in range(5):
            pts = skin_points(T, canon[l], weights[l]).numpy()
            out[:, l] = gap_of(pts).min(1)
        return out

    T_est = joint_transforms(hand, estimate_pose.detach().double(), estimate_trans.detach().double(), s64)
    want = gaps(T_est) <= 1e-3 * cfg.want_mm
    T_now = joint_transforms(hand, p64, t64, s64)
    now = gaps(T_now)
    cand = want & (now <= 1e-3 * cfg.reach_mm) & (now > 1e-3 * cfg.contact_mm)
    euler = hand.pose_to_euler(p64)  # [F, 15, 3]
    hi = hand.limits[:, 2, 1].detach().double()
    out = p64.clone()
    stats = {"frames": F, "want": int(want.sum()), "candidates": int(cand.sum()), "closed": 0,
             "stopped_by": {"contact": 0, "widening": 0, "reach": 0, "limit": 0, "steps": 0}}  # fmt: skip
    before, after = [], []
    for f, l in zip(*np.nonzero(cand), strict=True):
        j = torch.as_tensor(FINGER_JOINT_IDS[l])
        z0 = euler[f, j - 1, 2].clone()
        top = torch.maximum(hi[j - 1], z0)
        start = skin_points(T_now[f][None], canon[l], weights[l])[0]
        best, g_prev, why, chosen = 0, now[f, l], "steps", None
        for k0 in range(0, cfg.max_steps, _CHUNK):  # a few steps per batch; most fingers stop early
            ks = torch.arange(k0 + 1, min(k0 + _CHUNK, cfg.max_steps) + 1, dtype=torch.float64)
            z = torch.minimum(z0[None] + ks[:, None] * cfg.delta_z, top[None])  # [K, 3]
            eul = euler[f].expand(len(ks), -1, -1).clone()
            eul[:, j - 1, 2] = z
            cands = p64[f].expand(len(ks), -1, -1).clone()
            cands[:, j] = hand.euler_to_pose(eul, p64[f, :1].expand(len(ks), -1))[:, j]
            T = joint_transforms(hand, cands, t64[f].expand(len(ks), -1), s64)
            pts = skin_points(T, canon[l], weights[l])  # [K, n, 3]
            gap = gap_of(pts.numpy()).min(1)
            travel = (pts - start[None]).norm(dim=-1).amax(-1).numpy()
            at_top = (z >= top[None] - 1e-12).all(-1).numpy()
            why = None
            for k in range(len(ks)):
                if travel[k] > 1e-3 * cfg.reach_mm:
                    why = "reach"
                elif gap[k] > g_prev + 1e-5:
                    why = "widening"
                else:
                    best, g_prev, chosen = k0 + k + 1, gap[k], cands[k, j]
                    why = "contact" if gap[k] <= 1e-3 * cfg.contact_mm else "limit" if at_top[k] else None
                if why is not None:
                    break
            if why is not None:
                break
        why = why or "steps"
        stats["stopped_by"][why] += 1
        before.append(now[f, l])
        after.append(g_prev)
        if best:
            out[f, j] = chosen
            stats["closed"] += 1
    stats["gap_mm_before"] = round(1e3 * float(np.mean(before)), 3) if before else None
    stats["gap_mm_after"] = round(1e3 * float(np.mean(after)), 3) if after else None
    stats["time_s"] = time.perf_counter() - t0
    stats["config"] = asdict(cfg)
    # float → float64 → float is exact, so every joint not re-posed comes back bit for bit
    return out.to(pose.dtype), stats
