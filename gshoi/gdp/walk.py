"""Geometry-aware de-penetration (GDP, paper Algorithms 1–3): re-bend penetrating fingers.

Per frame the pose is decomposed into bone-local Euler angles (15 joints × 3: twist x,
abduction y, flexion z; the hand model's frames put flexion on z for every finger,
the thumb included, and positive z bends towards the palm). For each finger, PeneDepth
(:mod:`gshoi.gdp.cameras`) gives the penetration depth of its three bones. If any bone
penetrates (depth > ``eps``), the finger's three z angles are set to 0 (flat) and then

1. the root angle rises in steps of ``delta_z`` until any bone of the finger penetrates
   (or the joint's cap is reached: by default its input flexion, see ``GDPConfig.cap``),
   and steps back one;
2. the same for the middle joint (only the middle and tip bones move), then
3. for the tip joint.

The penetration depth is re-evaluated after every step (UpdatePD). Angles are always the
grid values ``k · delta_z`` (integer step counts, no accumulated rounding), which is what
lets the batched variant (:mod:`gshoi.gdp.batched`) reproduce the walk exactly. Only z angles
change; x and y are kept, and the axis-angle values of every joint that is not re-posed
are returned bit for bit.

A finger that penetrates even when flat cannot be freed by flexion: it is reported in
``stats["unfreed"]`` and keeps the less penetrating of its original and flat poses (sum of
the three bones' depths; ties keep the original).

Joints are the hand model's forward-kinematics keypoints (the paper regresses them from the
posed hand Gaussians, which for gshoi's hand is the same skeleton). Candidate poses only
move one finger, so both methods compute that finger's four keypoints with its own
three-link chain (:class:`FingerChain`, built once per frame from ``hand.forward`` and
checked against it); a hand model whose forward kinematics is not such a chain falls back
to full forward kinematics of every candidate.
"""

from __future__ import annotations

import logging
import time

import numpy as np
import torch
from torch import Tensor

from gshoi.gdp.cameras import FINGER_JOINT_IDS
from gshoi.gdp.problem import (
    GDPConfig,
    GDPResult,
    Problem,
    check_inputs,
    finish,
    initial_depths,
    prepare,
    resolve_unfreed,
    threads,
)

__all__ = ["depenetrate", "walk_paper"]

log = logging.getLogger(__name__)


def walk_paper(prob: Problem, f: int, l: int) -> tuple[np.ndarray, Tensor, bool]:
    """Algorithm 1's walk for one finger of one frame → (steps [3], depths [3], freed)."""
    eps, K = prob.cfg.eps, prob.steps[f, l]
    fr, fi = np.array([f]), np.array([l])

    def update_pd(k: np.ndarray) -> Tensor:  # Algorithm 3: compose, FK, PeneDepth (3 renders)
        prob.iterations += 1
        return prob.pene_depth(prob.finger_keypoints(fr, fi, k[None].copy()), (0, 1, 2))[0]

    k = np.zeros(3, dtype=np.int64)
    d = update_pd(k)  # flat finger
    if bool((d > eps).any()):
        return k, d, False
    for j in range(3):  # root, then middle, then tip
        while k[j] < K[j]:
            k[j] += 1
            d_new = update_pd(k)
            if bool((d_new > eps).any()):
                k[j] -= 1  # step back to the last pose without penetration
                break
            d = d_new
    return k, d, True


def depenetrate(
    hand,
    pose: Tensor,  # [F, 16, 3] axis-angle, MANO order
    trans: Tensor,  # [F, 3]
    gaussians,  # object Gaussians, unbatched [N]
    *,
    shape: Tensor | None = None,  # [S] or [F, S]
    method: str = "fast",
    config: GDPConfig | None = None,
) -> GDPResult:
    """Re-bend every finger whose bones penetrate the object Gaussians (paper Algorithm 1).

    method "paper" runs the per-finger δz walk with one render of 3 bone cameras per step;
    "fast" (:func:`gshoi.gdp.batched.run_fast`) finds the same angles with a few batched renders
    for all frames and fingers at once. Both return the same poses up to renderer rounding.
    stats: fingers_penetrating, fingers_fixed, unfreed [(frame, finger index)], iterations
    (poses evaluated), renders (depth maps), render_calls, time_s, initial_pd_mm / final_pd_mm
    ([F][5] deepest bone of each finger, mm), steps (flexion steps per re-posed finger).
    """
    cfg = config or GDPConfig()
    check_inputs(hand, pose, trans, gaussians, shape, method)
    t0 = time.perf_counter()
    with threads(cfg.threads), torch.no_grad():
        prob = prepare(hand, pose, trans, shape, gaussians, cfg)
        d0 = initial_depths(prob)  # [F, 5, 3]
        todo = [(f, l) for f, l in zip(*np.nonzero((d0 > cfg.eps).any(-1).cpu().numpy()), strict=True)]
        todo = [(int(f), int(l)) for f, l in todo]
        if method == "paper":
            plan = {}
            for f, l in todo:
                k, d, freed = walk_paper(prob, f, l)
                plan[(f, l)] = (k, d, True) if freed else resolve_unfreed(d0, f, l, k, d)
        else:
            from gshoi.gdp.batched import run_fast

            plan = run_fast(prob, todo)
            plan = {key: v if v[2] else resolve_unfreed(d0, *key, v[0], v[1]) for key, v in plan.items()}
        out, stats = finish(prob, d0, plan, t0, method)
    if not todo:
        out = pose.clone()  # nothing penetrates: the input, bit for bit
    else:
        out = out.to(pose.dtype)
        untouched = torch.ones(pose.shape[:2], dtype=torch.bool)
        for (f, l), (k, _, _) in plan.items():
            if k is not None:
                untouched[f, FINGER_JOINT_IDS[l]] = False
        out[untouched] = pose[untouched]
    if stats["unfreed"]:
        log.info(
            "GDP: %d finger(s) penetrate even when flat: %s", len(stats["unfreed"]), stats["unfreed_names"]
        )
    return GDPResult(pose=out, trans=trans.clone(), stats=stats)
