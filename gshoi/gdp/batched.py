"""Batched GDP: the paper's δz walk found with a few large renders instead of one per step.

The faithful walk (:func:`gshoi.gdp.walk.walk_paper`) raises one joint's flexion over the grid
k·δz, k = 1, 2, … and stops at the first k where any bone penetrates. That first index
only depends on the depths at the grid angles, so here every candidate angle of every
(frame, finger) that needs it is posed (the finger's own chain,
:class:`gshoi.gdp.cameras.FingerChain`, the same numbers the faithful walk uses), its bone
cameras are built and all of them go to the renderer in one call per chunk of
``GDPConfig.chunk`` angles; scanning continues only
for fingers that have not met the surface yet. The three stages (root, middle, tip) run
in turn, each batched over all frames and fingers. Only the bones a joint moves are
rendered (the root bone cannot change while the middle joint turns), and the walk's
known results are reused, so the stopping indices, and hence the angles, are those of the
faithful walk (same grid, same cameras, and keypoints that are bit-identical however the
candidates are batched). Each joint's scan ends at its cap (``GDPConfig.cap``: by default
its input flexion), which bounds the candidates.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["run_fast"]

_STAGE_BONES = ((0, 1, 2), (1, 2), (2,))  # bones moved by the root, middle and tip joint


def _scan_stage(
    prob, frames: np.ndarray, fingers: np.ndarray, k: np.ndarray, d: Tensor, stage: int, first: int
) -> np.ndarray:
    """Raise joint ``stage`` of each item from ``first`` until a bone penetrates or the limit.

    frames, fingers: [n]; k: [n, 3] steps (updated in place); d: [n, 3] depths of the current
    state (updated in place). Returns a bool [n]: True where the very first candidate
    (``first``) already penetrates.
    """
    n = len(frames)
    eps, chunk, bones = prob.cfg.eps, prob.cfg.chunk, _STAGE_BONES[stage]
    limit = prob.steps[frames, fingers, stage]  # [n]
    start = np.full(n, first, dtype=np.int64)
    active = start <= limit
    blocked_first = np.zeros(n, dtype=bool)
    while active.any():
        items = np.nonzero(active)[0]
        stop = np.minimum(start[items] + chunk, limit[items] + 1)  # exclusive
        chunk *= 2  # later rounds: the fingers still scanning are far from contact
        counts = stop - start[items]
        rep = np.repeat(items, counts)
        kval = np.concatenate([np.arange(a, b) for a, b in zip(start[items], stop, strict=True)])
        ks = k[rep].copy()
        ks[:, stage] = kval
        dep = prob.pene_depth(prob.finger_keypoints(frames[rep], fingers[rep], ks), bones)  # [M, nb]
        prob.iterations += len(rep)
        full = d[torch.as_tensor(rep)].clone()
        full[:, list(bones)] = dep
        pen = (full > eps).any(-1).numpy()
        offset = 0
        for i, c in zip(items, counts, strict=True):
            seg = pen[offset : offset + c]
            hit = np.nonzero(seg)[0]
            if len(hit):
                h = int(hit[0])
                if h == 0 and start[i] == first:
                    blocked_first[i] = True
                    if first == 0:  # the flat finger penetrates: report its depths
                        k[i, stage] = 0
                        d[i] = full[offset]
                    else:  # the state before the stage stays (its depths are already in d)
                        k[i, stage] = first - 1
                elif h > 0:  # step back one: the previous candidate of this chunk
                    k[i, stage] = start[i] + h - 1
                    d[i] = full[offset + h - 1]
                # h == 0 in a later chunk: the last candidate of the previous chunk, already stored
                active[i] = False
            else:
                k[i, stage] = start[i] + c - 1
                d[i] = full[offset + c - 1]
                start[i] += c
                active[i] = start[i] <= limit[i]
            offset += c
    return blocked_first


def run_fast(prob, todo: list[tuple[int, int]]) -> dict:
    """(frame, finger) pairs → {(f, l): (steps [3], depths [3], freed)}, like the faithful walk."""
    if not todo:
        return {}
    frames = np.array([f for f, _ in todo], dtype=np.int64)
    fingers = np.array([l for _, l in todo], dtype=np.int64)
    n = len(todo)
    k = np.zeros((n, 3), dtype=np.int64)
    d: Tensor = prob.pose.new_zeros(n, 3)
    blocked = _scan_stage(prob, frames, fingers, k, d, 0, 0)  # k = 0 is the flat finger
    freed = ~blocked
    idx = np.nonzero(freed)[0]
    for stage in (1, 2):
        if len(idx) == 0:
            break
        ks, ds = k[idx], d[torch.as_tensor(idx)]
        _scan_stage(prob, frames[idx], fingers[idx], ks, ds, stage, 1)
        k[idx], d[torch.as_tensor(idx)] = ks, ds
    return {(int(f), int(l)): (k[i].copy(), d[i].clone(), bool(freed[i])) for i, (f, l) in enumerate(todo)}
