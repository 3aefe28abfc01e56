"""Synthetic MANO-format models for the tests (the real MANO files are licensed, never available).

:func:`make_model` builds a random but valid right hand in MANO's pickle layout: a hand-like
skeleton, 778 vertices around its bones, a sparse averaging joint regressor, nearest-bone
skinning weights and an orthonormal PCA basis; :func:`mirror_model` is its left hand and
:func:`write` pickles a model like the original files. Used by the ManoHand, MANO-sequence and
MuJoCo-scene tests; importable as ``synthetic_mano`` because ``tests/`` is on ``sys.path`` (see
tests/conftest.py).
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import scipy.sparse

from gshoi.hand.topology import FINGER_JOINTS, FINGERS, MANO_PARENTS, MANO_TIP_VERTEX_IDS

V, NJ = 778, 16
TIP_OF_FINGER = dict(zip(FINGERS, MANO_TIP_VERTEX_IDS, strict=True))
MIRROR = np.array([1.0, 1.0, -1.0])  # through z = 0: a right hand becomes a left hand


def _skeleton() -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Right hand, metres: fingers +x, palm facing +y, thumb towards +z. Joints and tips."""
    J = np.zeros((NJ, 3))
    tips = {}
    mcp = {"index": (0.066, 0.0, 0.026), "middle": (0.069, 0.0, 0.006),
           "ring": (0.066, 0.0, -0.014), "pinky": (0.060, 0.0, -0.032)}  # fmt: skip
    lengths = {"index": (0.045, 0.028, 0.024), "middle": (0.050, 0.032, 0.026),
               "ring": (0.047, 0.031, 0.025), "pinky": (0.037, 0.024, 0.022)}  # fmt: skip
    splay = {"index": 0.08, "middle": 0.0, "ring": -0.08, "pinky": -0.18}
    for f in ("index", "middle", "ring", "pinky"):
        d = np.array([np.cos(splay[f]), 0.0, np.sin(splay[f])])
        p = np.array(mcp[f])
        for k, L in zip(FINGER_JOINTS[f], lengths[f], strict=True):
            J[k] = p
            p = p + L * d
        tips[f] = p
    p = np.array([0.022, 0.010, 0.020])
    for k, d, L in zip(FINGER_JOINTS["thumb"], [(0.7, 0.15, 0.7), (0.8, 0.1, 0.59),
                       (0.82, 0.08, 0.56)], (0.046, 0.037, 0.031), strict=True):  # fmt: skip
        J[k] = p
        p = p + L * np.array(d) / np.linalg.norm(d)
    tips["thumb"] = p
    return J, tips


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def make_model(seed: int = 0) -> dict:
    """A random, valid right-hand model in MANO's pickle layout."""
    rng = np.random.default_rng(seed)
    J, tips = _skeleton()
    child = {0: J[4]}
    for f in FINGERS:
        ids = FINGER_JOINTS[f]
        child.update({ids[0]: J[ids[1]], ids[1]: J[ids[2]], ids[2]: tips[f]})
    verts = np.zeros((V, 3))
    free = [i for i in range(V) if i not in MANO_TIP_VERTEX_IDS]
    reg = scipy.sparse.lil_matrix((NJ, V))
    for k in range(NJ):  # 8 vertices symmetric about each joint: the regressor averages them
        ids = free[8 * k : 8 * k + 8]
        offsets = rng.normal(size=(4, 3)) * 0.004
        verts[ids] = J[k] + np.concatenate([offsets, -offsets])
        reg[k, ids] = 1.0 / 8
    for f in FINGERS:
        verts[TIP_OF_FINGER[f]] = tips[f]
    for i in free[8 * NJ :]:  # the rest scattered around random bones
        k = rng.integers(NJ)
        verts[i] = J[k] + rng.uniform() * (child[k] - J[k]) + rng.normal(size=3) * 0.005
    dist = np.stack([_segment_distance(verts, J[k], child[k]) for k in range(NJ)], axis=1)
    weights = np.exp(-((dist / 0.008) ** 2)) + 1e-9
    weights /= weights.sum(1, keepdims=True)
    mean = np.zeros((15, 3))
    mean[:, 2] = 0.25  # the relaxed hand: fingers bend about world z, towards the palm (+y)
    mean[12:] = rng.normal(size=(3, 3)) * 0.05  # thumb
    parents = np.array(MANO_PARENTS, dtype=np.int64)
    parents[0] = 2**32 - 1  # as in MANO's files
    return {
        "v_template": verts,
        "shapedirs": rng.normal(size=(V, 3, 10)) * 1e-3,
        "posedirs": rng.normal(size=(V, 3, 135)) * 1e-3,
        "J_regressor": reg.tocsc(),
        "weights": weights,
        "kintree_table": np.stack([parents, np.arange(NJ)]),
        "f": np.stack([rng.choice(V, 3, replace=False) for _ in range(1538)]).astype(np.uint32),
        "hands_components": np.linalg.qr(rng.normal(size=(45, 45)))[0],
        "hands_mean": mean.ravel(),
        "bs_style": "lbs",
        "bs_type": "lrotmin",
        "J": J,
        "scale": np.float64(1.0),
    }


def mirror_model(data: dict) -> dict:
    """The left hand: the mirror image of ``data`` through z = 0."""
    out = dict(data)
    m = MIRROR
    out["v_template"] = data["v_template"] * m
    out["shapedirs"] = data["shapedirs"] * m[None, :, None]
    # posedirs act on vec(R_k − I); mirroring maps (R − I)_ij to m_i m_j (R − I)_ij.
    feat_sign = np.tile(np.outer(m, m).ravel(), 15)
    out["posedirs"] = data["posedirs"] * m[None, :, None] * feat_sign
    out["f"] = data["f"][:, ::-1].copy()
    aa_sign = np.tile(-m, 15)  # axis-angle is a pseudo-vector: aa' = −M aa
    out["hands_mean"] = data["hands_mean"] * aa_sign
    out["hands_components"] = data["hands_components"] * aa_sign
    return out


def write(path: Path, obj: object, protocol: int = 2) -> Path:
    path.write_bytes(pickle.dumps(obj, protocol=protocol))
    return path
