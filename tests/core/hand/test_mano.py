"""ManoHand and the restricted MANO unpickler, on synthetic MANO-format models.

The real MANO files are licensed and never available in tests: each test builds a random
but valid model (a hand-like skeleton, 778 vertices around its bones, a sparse joint
regressor, nearest-bone skinning weights; tests/synthetic_mano.py) and pickles it like the
original files.
"""

from __future__ import annotations

import os
import pickle
import re
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import torch
from scipy.spatial.transform import Rotation
from synthetic_mano import MIRROR, NJ, TIP_OF_FINGER, V, make_model, mirror_model, write

from gshoi.errors import FileFormatError, GshoiError, MissingFileError, UnsafePickleError
from gshoi.hand.base import HandModel
from gshoi.hand.mano import ManoHand
from gshoi.hand.safe_pickle import safe_load_pickle, safe_loads_pickle, to_array
from gshoi.hand.topology import (
    FINGER_JOINTS,
    FINGERS,
    KEYPOINT_NAMES,
    KEYPOINT_OF_JOINT,
    KEYPOINTS_FROM_MANO21,
    MANO_TIP_VERTEX_IDS,
    joint_limits,
    mirror_limits,
)


@pytest.fixture(scope="module")
def data() -> dict:
    return make_model()


@pytest.fixture(scope="module")
def hand(data, tmp_path_factory) -> ManoHand:
    path = write(tmp_path_factory.mktemp("mano") / "model.pkl", data)
    return ManoHand(path)


def random_pose(n: int, scale: float = 0.3, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, NJ, 3, generator=g, dtype=torch.float64) * scale


# ---------------------------------------------------------------------------- forward


def test_loads_and_forward_shapes(hand):
    assert isinstance(hand, HandModel)
    assert (hand.name, hand.side, hand.shape_dim, hand.num_vertices) == ("mano", "right", 10, V)
    assert hand.faces.shape == (1538, 3) and hand.faces.dtype == np.int64
    assert hand.limits.shape == (15, 3, 2)
    out = hand.forward(random_pose(3), torch.zeros(3, 3, dtype=torch.float64), with_vertices=True)
    assert out.joints.shape == (3, 16, 3) and out.keypoints.shape == (3, 21, 3)
    assert out.transforms.shape == (3, 16, 4, 4) and out.frames.shape == (3, 16, 4, 4)
    assert out.vertices.shape == (3, V, 3) and out.vertices.dtype == torch.float64
    assert "side='right'" in repr(hand) and "model.pkl" in repr(hand)


def test_zero_pose_gives_template(hand, data):
    z = torch.zeros(2, NJ, 3, dtype=torch.float64)
    out = hand.forward(z, torch.zeros(2, 3, dtype=torch.float64), torch.zeros(10), with_vertices=True)
    v0 = torch.from_numpy(data["v_template"])
    torch.testing.assert_close(out.vertices, v0.expand(2, -1, -1), atol=1e-12, rtol=0)
    J = data["J_regressor"] @ data["v_template"]
    torch.testing.assert_close(out.joints[0], torch.from_numpy(J), atol=1e-12, rtol=0)
    np.testing.assert_allclose(J, data["J"], atol=1e-12)  # the regressor averages exactly
    eye = torch.eye(4, dtype=torch.float64).expand(2, NJ, 4, 4)
    torch.testing.assert_close(out.transforms, eye, atol=1e-12, rtol=0)


def test_global_rotation_rotates_about_root(hand, data):
    aa = np.array([0.3, -1.1, 0.7])
    pose = torch.zeros(1, NJ, 3, dtype=torch.float64)
    pose[0, 0] = torch.from_numpy(aa)
    out = hand.forward(pose, with_vertices=True)
    R = Rotation.from_rotvec(aa).as_matrix()
    J = data["J_regressor"] @ data["v_template"]
    expect = (data["v_template"] - J[0]) @ R.T + J[0]
    np.testing.assert_allclose(out.vertices[0].numpy(), expect, atol=1e-10)
    np.testing.assert_allclose(out.joints[0].numpy(), (J - J[0]) @ R.T + J[0], atol=1e-10)


def test_trans_adds_exactly(hand):
    pose, betas = random_pose(4), torch.randn(4, 10, dtype=torch.float64)
    trans = torch.randn(4, 3, dtype=torch.float64)
    a = hand.forward(pose, None, betas, with_vertices=True)
    b = hand.forward(pose, trans, betas, with_vertices=True)
    for x, y in [(a.vertices, b.vertices), (a.joints, b.joints), (a.keypoints, b.keypoints)]:
        torch.testing.assert_close(y, x + trans[:, None], atol=1e-12, rtol=0)
    torch.testing.assert_close(b.transforms[..., :3, 3], a.transforms[..., :3, 3] + trans[:, None])
    torch.testing.assert_close(b.frames[..., :3, 3], b.joints)


def _reference_lbs(data: dict, pose: np.ndarray, betas: np.ndarray, trans: np.ndarray):
    """Brute-force MANO in numpy: explicit loops over joints, scipy's rotations."""
    v = data["v_template"] + np.tensordot(data["shapedirs"], betas, axes=([2], [0]))
    J = np.asarray(data["J_regressor"].todense()) @ v
    R = Rotation.from_rotvec(pose).as_matrix()  # [16, 3, 3]
    features = np.concatenate([(R[k] - np.eye(3)).ravel() for k in range(1, NJ)])
    v = v + np.tensordot(data["posedirs"], features, axes=([2], [0]))
    parent = {int(c): int(p) for p, c in data["kintree_table"].T if c != 0}
    G_R, G_t = [R[0]], [J[0]]
    for k in range(1, NJ):
        p = parent[k]
        G_R.append(G_R[p] @ R[k])
        G_t.append(G_t[p] + G_R[p] @ (J[k] - J[p]))
    out = np.zeros_like(v)
    for k in range(NJ):
        out += data["weights"][:, k : k + 1] * ((v - J[k]) @ G_R[k].T + G_t[k])
    return out + trans, np.stack(G_t) + trans


@pytest.mark.parametrize("blend_shapes", [False, True])
def test_lbs_matches_bruteforce(data, blend_shapes):
    model = dict(data)
    if not blend_shapes:
        model["posedirs"] = np.zeros_like(data["posedirs"])
    hand = ManoHand.from_dict(model, side="right")
    pose, betas = random_pose(2, 0.5, seed=7), torch.randn(2, 10, dtype=torch.float64)
    trans = torch.randn(2, 3, dtype=torch.float64) * 0.1
    out = hand.forward(pose, trans, betas, with_vertices=True)
    for b in range(2):
        verts, joints = _reference_lbs(model, pose[b].numpy(), betas[b].numpy(), trans[b].numpy())
        np.testing.assert_allclose(out.vertices[b].numpy(), verts, atol=1e-10)
        np.testing.assert_allclose(out.joints[b].numpy(), joints, atol=1e-10)
    # The cheap tip-only path (no vertices) gives the same keypoints.
    torch.testing.assert_close(hand.forward(pose, trans, betas).keypoints, out.keypoints)


def test_keypoints_order_and_tips(hand):
    out = hand.forward(random_pose(3), with_vertices=True)
    torch.testing.assert_close(out.keypoints[:, KEYPOINT_OF_JOINT], out.joints)
    mano21 = torch.cat([out.joints, out.vertices[:, list(MANO_TIP_VERTEX_IDS)]], dim=1)
    torch.testing.assert_close(out.keypoints, mano21[:, KEYPOINTS_FROM_MANO21])
    for f in FINGERS:
        tip = out.keypoints[:, KEYPOINT_NAMES.index(f"{f}_tip")]
        torch.testing.assert_close(tip, out.vertices[:, TIP_OF_FINGER[f]])
    rest = hand.rest_keypoints()
    assert rest.shape == (21, 3)
    zero = hand.forward(torch.zeros(1, NJ, 3)).keypoints[0]
    torch.testing.assert_close(rest, zero)
    assert hand.rest_keypoints(torch.zeros(2, 10)).shape == (2, 21, 3)


def test_gradients_reach_pose_and_betas(hand):
    pose = torch.zeros(2, NJ, 3, dtype=torch.float64, requires_grad=True)
    betas = torch.zeros(2, 10, dtype=torch.float64, requires_grad=True)
    out = hand.forward(pose, None, betas, with_vertices=True)
    (out.vertices.square().sum() + out.keypoints.sum() + out.frames.sum()).backward()
    for g in (pose.grad, betas.grad):
        assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_float32_follows_inputs(hand):
    pose = random_pose(2)
    a = hand.forward(pose, with_vertices=True)
    b = hand.forward(pose.float(), with_vertices=True)
    assert b.vertices.dtype == torch.float32 and b.joints.dtype == torch.float32
    torch.testing.assert_close(b.vertices.double(), a.vertices, atol=1e-5, rtol=0)


def test_flat_hand_mean_false_adds_the_mean(data):
    flat = ManoHand.from_dict(data, side="right")
    relaxed = ManoHand.from_dict(data, side="right", flat_hand_mean=False)
    mean = torch.zeros(1, NJ, 3, dtype=torch.float64)
    mean[0, 1:] = torch.from_numpy(data["hands_mean"].reshape(15, 3))
    a = relaxed.forward(torch.zeros(1, NJ, 3, dtype=torch.float64), with_vertices=True)
    torch.testing.assert_close(a.vertices, flat.forward(mean, with_vertices=True).vertices)
    pose = random_pose(5, 0.2)
    euler = relaxed.pose_to_euler(pose)
    torch.testing.assert_close(euler, flat.pose_to_euler(pose + mean))
    torch.testing.assert_close(relaxed.euler_to_pose(euler, pose[:, 0]), pose)
    no_mean = {k: v for k, v in data.items() if k != "hands_mean"}
    with pytest.raises(FileFormatError, match="hands_mean"):
        ManoHand.from_dict(no_mean, side="right", flat_hand_mean=False)


def test_pca_components(hand, data):
    comps, mean = hand.pca_components()
    np.testing.assert_array_equal(comps.numpy(), data["hands_components"])
    np.testing.assert_array_equal(mean.numpy(), data["hands_mean"])
    no_pca = {k: v for k, v in data.items() if k != "hands_components"}
    assert ManoHand.from_dict(no_pca, side="right").pca_components() is None


# ---------------------------------------------------------------------------- bone frames


def test_euler_round_trip(hand):
    pose = random_pose(64, 0.35, seed=3)
    euler = hand.pose_to_euler(pose)
    assert euler.shape == (64, 15, 3)
    torch.testing.assert_close(hand.euler_to_pose(euler, pose[:, 0]), pose, atol=1e-9, rtol=0)
    e = (torch.rand(64, 15, 3, dtype=torch.float64) - 0.5) * 1.2
    back = hand.pose_to_euler(hand.euler_to_pose(e, torch.zeros(3, dtype=torch.float64)))
    torch.testing.assert_close(back, e, atol=1e-9, rtol=0)


def test_frames_follow_the_bones(hand):
    out = hand.forward(random_pose(4, 0.4, seed=5))
    R = out.frames[..., :3, :3]
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye, atol=1e-10, rtol=0)
    assert torch.allclose(torch.linalg.det(R), torch.ones(4, NJ, dtype=torch.float64))
    for f in FINGERS:
        a, b, c = FINGER_JOINTS[f]
        for k, nxt in ((a, b), (b, c)):
            bone = out.joints[:, nxt] - out.joints[:, k]
            torch.testing.assert_close(R[:, k, :, 0], bone / bone.norm(dim=-1, keepdim=True))
    rest = hand.rest_frames
    x0, y0, z0 = rest[0].T  # hand frame of the synthetic right hand: +x, +y palm, +z thumb
    assert x0[0] > 0.99 and y0[1] > 0.99 and z0[2] > 0.99


def test_positive_flexion_bends_towards_palm(hand):
    tip = KEYPOINT_NAMES.index("index_tip")
    euler = torch.zeros(15, 3, dtype=torch.float64)
    euler[0, 2] = 0.6  # index MCP flexion
    pose = hand.euler_to_pose(euler, torch.zeros(3, dtype=torch.float64))
    moved = hand.forward(pose).keypoints[0, tip] - hand.rest_keypoints()[tip].double()
    assert moved[1] > 0.01  # palm faces +y
    torch.testing.assert_close(hand.pose_to_euler(pose), euler, atol=1e-9, rtol=0)


def test_left_hand_is_the_mirror_image(data, hand):
    left = ManoHand.from_dict(mirror_model(data))
    assert left.side == "left"  # from the geometry: the mean pose curls towards the palm
    torch.testing.assert_close(left.limits, torch.as_tensor(mirror_limits(joint_limits())).float())
    pose, betas = random_pose(3, 0.4, seed=9), torch.randn(3, 10, dtype=torch.float64)
    m = torch.from_numpy(MIRROR)
    a = hand.forward(pose, None, betas, with_vertices=True)
    b = left.forward(pose * -m, None, betas, with_vertices=True)
    torch.testing.assert_close(b.vertices, a.vertices * m, atol=1e-10, rtol=0)
    torch.testing.assert_close(b.keypoints, a.keypoints * m, atol=1e-10, rtol=0)
    # In the bone frames a mirrored pose keeps its flexion and flips twist and abduction.
    flip = torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64)
    e_r, e_l = hand.pose_to_euler(pose), left.pose_to_euler(pose * -m)
    torch.testing.assert_close(e_l, e_r * flip, atol=1e-9, rtol=0)


def test_side_resolution(data, tmp_path, caplog):
    assert ManoHand.from_dict(data).side == "right"  # geometry
    no_mean = {k: v for k, v in data.items() if k != "hands_mean"}
    assert ManoHand(write(tmp_path / "MANO_LEFT.pkl", no_mean)).side == "left"  # file name
    with pytest.raises(GshoiError, match="side="):
        ManoHand.from_dict(no_mean)
    with caplog.at_level("WARNING"):
        assert ManoHand.from_dict(data, side="left").side == "left"  # the argument wins
    assert "geometry says right" in caplog.text
    with pytest.raises(GshoiError, match="'right' or 'left'"):
        ManoHand.from_dict(data, side="up")


# ---------------------------------------------------------------------------- loading


@pytest.fixture
def fake_chumpy(monkeypatch):
    """A stand-in ``chumpy.ch.Ch`` importable while pickling (and removed afterwards)."""
    pkg, mod = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x
            self._dirty_vars = {"x"}
            self._itr = None

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    mod.Ch = Ch
    pkg.ch = mod
    monkeypatch.setitem(sys.modules, "chumpy", pkg)
    monkeypatch.setitem(sys.modules, "chumpy.ch", mod)
    return Ch


@pytest.mark.parametrize("protocol", [0, 2])
def test_chumpy_fields_load_without_chumpy(data, fake_chumpy, monkeypatch, tmp_path, protocol):
    model = dict(data, shapedirs=fake_chumpy(data["shapedirs"]))
    model["v_template"] = fake_chumpy(data["v_template"])
    raw = pickle.dumps({"a": fake_chumpy(np.arange(6.0).reshape(2, 3))}, protocol=protocol)
    path = write(tmp_path / "MANO_RIGHT.pkl", model, protocol)
    monkeypatch.delitem(sys.modules, "chumpy.ch")
    monkeypatch.delitem(sys.modules, "chumpy")
    (tmp_path / "small.pkl").write_bytes(raw)
    loaded = safe_load_pickle(tmp_path / "small.pkl")
    np.testing.assert_array_equal(loaded["a"], np.arange(6.0).reshape(2, 3))
    assert isinstance(loaded["a"], np.ndarray)
    hand = ManoHand(path)
    rest = hand.forward(torch.zeros(1, NJ, 3, dtype=torch.float64), with_vertices=True).vertices
    np.testing.assert_allclose(rest[0].numpy(), data["v_template"], atol=1e-12)


def test_chumpy_without_data_is_a_clear_error(fake_chumpy, tmp_path):
    ch = fake_chumpy(np.zeros(3))
    del ch.x
    path = write(tmp_path / "m.pkl", {"shapedirs": ch})
    with pytest.raises(FileFormatError, match="no 'x'") as err:
        safe_load_pickle(path)
    assert "m.pkl" in str(err.value) and "shapedirs" in str(err.value)


def test_chumpy_expression_in_a_required_key(data, monkeypatch, tmp_path):
    mod = types.ModuleType("chumpy.reordering")

    class transpose:  # chumpy's lazy transpose
        def __init__(self, a):
            self.a = a

    transpose.__module__, transpose.__qualname__ = "chumpy.reordering", "transpose"
    mod.transpose = transpose
    pkg = types.ModuleType("chumpy")
    pkg.reordering = mod
    monkeypatch.setitem(sys.modules, "chumpy", pkg)
    monkeypatch.setitem(sys.modules, "chumpy.reordering", mod)
    path = write(tmp_path / "expr.pkl", dict(data, posedirs=transpose(data["posedirs"])))
    monkeypatch.delitem(sys.modules, "chumpy.reordering")
    monkeypatch.delitem(sys.modules, "chumpy")
    with pytest.raises(FileFormatError, match="'posedirs' is a chumpy expression") as err:
        ManoHand(path, side="right")
    assert "chumpy.reordering.transpose" in str(err.value) and "expr.pkl" in str(err.value)


@pytest.mark.parametrize("names", ["python2", "python3"])
def test_legacy_and_new_module_names(data, tmp_path, names):
    """Pickles naming copy_reg/__builtin__/numpy.core/scipy.sparse.csc, or the new names."""
    raw = pickle.dumps(data, protocol=0)  # Python 3 writes copy_reg and __builtin__ here
    assert b"ccopy_reg\n_reconstructor" in raw and b"c__builtin__\nobject" in raw
    if names == "python2":
        swaps = [(b"numpy._core.multiarray", b"numpy.core.multiarray"),
                 (b"scipy.sparse._csc", b"scipy.sparse.csc")]  # fmt: skip
    else:
        swaps = [(b"ccopy_reg\n", b"ccopyreg\n"), (b"c__builtin__\n", b"cbuiltins\n")]
    for new, old in swaps:
        assert new in raw
        raw = raw.replace(new, old)
    (tmp_path / "legacy.pkl").write_bytes(raw)
    hand = ManoHand(tmp_path / "legacy.pkl", side="right")
    np.testing.assert_allclose(hand.rest_keypoints().double()[0].numpy(), data["J"][0], atol=1e-7)


class _RunsShell:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"echo pwned > {self.marker}",))


class _Evals:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w').write('pwned')",))


@pytest.mark.parametrize("evil", [_RunsShell, _Evals])
def test_malicious_pickles_are_refused(data, tmp_path, evil):
    marker = tmp_path / "marker"
    path = write(tmp_path / "MANO_RIGHT.pkl", {"v_template": data["v_template"], "x": evil(marker)})
    with pytest.raises(UnsafePickleError) as err:
        ManoHand(path)
    msg = str(err.value)
    assert str(path) in msg
    assert re.search(r"refused to load ((posix|nt|os)\.system|(__builtin__|builtins)\.eval)", msg)
    assert not marker.exists()


def test_missing_file(tmp_path):
    with pytest.raises(MissingFileError, match=r"nope\.pkl"):
        ManoHand(tmp_path / "nope.pkl")


@pytest.mark.parametrize("kind", ["truncated", "garbage", "empty"])
def test_broken_files(data, tmp_path, kind):
    raw = pickle.dumps(data, protocol=2)
    content = {"truncated": raw[: len(raw) // 3], "garbage": np.random.default_rng(0).bytes(4096),
               "empty": b""}[kind]  # fmt: skip
    path = tmp_path / f"{kind}.pkl"
    path.write_bytes(content)
    with pytest.raises(FileFormatError, match=rf"{kind}\.pkl"):
        ManoHand(path)


def test_not_a_dict(tmp_path):
    with pytest.raises(FileFormatError, match="dict"):
        ManoHand(write(tmp_path / "list.pkl", [1, 2, 3]))


def test_missing_key(data, tmp_path):
    model = {k: v for k, v in data.items() if k != "weights"}
    path = write(tmp_path / "nokey.pkl", model)
    with pytest.raises(FileFormatError, match="'weights'") as err:
        ManoHand(path)
    assert "nokey.pkl" in str(err.value) and "(778, 16)" in str(err.value)


def test_wrong_shape(data, tmp_path):
    path = write(tmp_path / "shape.pkl", dict(data, posedirs=np.zeros((V, 3, 10))))
    with pytest.raises(FileFormatError) as err:
        ManoHand(path)
    msg = str(err.value)
    assert "'posedirs'" in msg and "(778, 3, 135)" in msg and "(778, 3, 10)" in msg
    assert "shape.pkl" in msg


def test_wrong_tree(data):
    kt = data["kintree_table"].copy()
    kt[0, 2] = 0  # index PIP hung on the wrist
    with pytest.raises(FileFormatError, match="kintree_table"):
        ManoHand.from_dict(dict(data, kintree_table=kt), side="right")


def test_old_scipy_sparse_layout_and_in_memory_loading():
    """An old scipy's csc state (with 'format', '_shape') densifies; bytes load too."""
    dense = np.arange(12.0).reshape(3, 4) % 3
    m = scipy.sparse.csc_matrix(dense)
    old = scipy.sparse.csc_matrix.__new__(scipy.sparse.csc_matrix)
    old.__dict__.update(_shape=(3, 4), data=m.data, indices=m.indices, indptr=m.indptr,
                        format="csc", maxprint=50)  # fmt: skip
    loaded = safe_loads_pickle(pickle.dumps({"J_regressor": old}, protocol=2), "mem.pkl")
    np.testing.assert_array_equal(to_array(loaded["J_regressor"], "J", "mem.pkl"), dense)
    with pytest.raises(FileFormatError, match=r"mem\.pkl"):
        safe_loads_pickle(b"\x80\x02}q\x00(X", "mem.pkl")


def test_fit_pose_and_calibration_work_on_mano(hand):
    # The fitting code is model-agnostic: the same solver recovers MANO poses and betas.
    from gshoi.hand.fit import calibrate_shape, fit_pose

    g = torch.Generator().manual_seed(11)
    lim = hand.limits.double()
    euler = lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(6, 15, 3, generator=g, dtype=torch.float64)
    euler = 0.5 * euler  # well inside the limits
    pose = hand.euler_to_pose(euler, torch.randn(6, 3, generator=g, dtype=torch.float64))
    betas = 0.5 * torch.randn(10, generator=g, dtype=torch.float64)
    target = hand(pose, shape=betas).keypoints
    res = fit_pose(hand, target.unsqueeze(1), shape=betas, iterations=50)
    assert float(res.keypoint_error.mean()) < 1e-3
    shape = calibrate_shape(hand, target)
    from gshoi.hand.topology import KEYPOINT_PARENTS

    par = list(KEYPOINT_PARENTS[1:])

    def bones(b):
        kp = hand.rest_keypoints(b)
        return (kp[1:] - kp[par]).norm(dim=-1)

    # Tip "bones" end at a skin vertex that pose blend shapes move, so only joint-to-joint
    # bones are exactly recoverable from posed frames.
    joint_bones = [b - 1 for b in range(1, 21) if b % 4 != 0]
    torch.testing.assert_close(bones(shape)[joint_bones], bones(betas)[joint_bones], atol=1e-3, rtol=0)
