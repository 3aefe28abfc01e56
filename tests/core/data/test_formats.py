"""gshoi.data.formats: GeneOH/TOCH/GRAB-style MANO sequences on a synthetic MANO model.

The real MANO files are licensed: the model here is random but valid (a hand-like
skeleton, vertices around the joints, an averaging joint regressor, nearest-bone weights,
an orthonormal PCA basis: tests/synthetic_mano.py). Expected keypoints come from
ManoHand.forward on the pose written into the file.
"""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from synthetic_mano import make_model, write

from gshoi.data.formats import load_mano_sequence, read_params
from gshoi.errors import FileFormatError, GshoiError, UnsafePickleError
from gshoi.hand.mano import ManoHand

F = 6


@pytest.fixture(scope="module")
def mano_path(tmp_path_factory):
    return write(tmp_path_factory.mktemp("mano") / "MANO_RIGHT.pkl", make_model())


@pytest.fixture(scope="module")
def hand(mano_path):
    return ManoHand(mano_path, side="right")


@pytest.fixture(scope="module")
def seq():
    rng = np.random.default_rng(5)
    return {
        "go": rng.normal(size=(F, 3)) * 0.3,
        "pca": rng.normal(size=(F, 24)) * 0.5,
        "aa": rng.normal(size=(F, 45)) * 0.2,
        "trans": rng.normal(size=(F, 3)) * 0.05,
        "betas": rng.normal(size=10) * 0.5,
    }


def _expected(hand, go, finger45, trans, betas) -> np.ndarray:
    """Keypoints by ManoHand.forward (flat-template convention) on the decoded pose."""
    pose = torch.as_tensor(np.concatenate([go[:, None], finger45.reshape(-1, 15, 3)], 1))
    out = hand.forward(pose, torch.as_tensor(trans), torch.as_tensor(betas))
    return out.keypoints.numpy()


def test_geneoh_npz_axis_angle(tmp_path, hand, mano_path, seq):
    path = tmp_path / "seq.npz"
    np.savez(path, global_orient=seq["go"], hand_pose=seq["aa"], transl=seq["trans"], betas=seq["betas"])
    tr = load_mano_sequence(path, hand, object_id="mug")
    assert len(tr) == F and tr.hand_model == f"mano:{mano_path}" and tr.object_id == "mug"
    np.testing.assert_allclose(tr.finger_pose.reshape(F, 45), seq["aa"], atol=1e-6)
    np.testing.assert_allclose(
        tr.keypoints, _expected(hand, seq["go"], seq["aa"], seq["trans"], seq["betas"]), atol=1e-5
    )
    # Round trip: a ManoHand (flat_hand_mean=True) reproduces the stored keypoints from the stored pose.
    again = hand.forward(
        tr.pose.double(), torch.as_tensor(tr.trans).double(), torch.as_tensor(tr.shape).double()
    )
    np.testing.assert_allclose(again.keypoints.numpy(), tr.keypoints, atol=1e-5)
    # A model path instead of a ManoHand gives the same track.
    tr2 = load_mano_sequence(path, mano_path)
    np.testing.assert_allclose(tr2.keypoints, tr.keypoints, atol=1e-6)


def test_pca_pkl_with_root_orient_and_per_frame_betas(tmp_path, hand, seq):
    comps = make_model()["hands_components"]
    path = tmp_path / "toch.pkl"
    with open(path, "wb") as fh:
        pickle.dump(
            {
                "root_orient": seq["go"],
                "hand_pose": seq["pca"],
                "trans": seq["trans"],
                "betas": np.tile(seq["betas"], (F, 1)),
                "fps": 60.0,
            },
            fh,
        )
    tr = load_mano_sequence(path, hand)
    finger = seq["pca"] @ comps[:24]  # independent decoding: coefficients times the first 24 rows
    np.testing.assert_allclose(tr.finger_pose.reshape(F, 45), finger, atol=1e-6)
    np.testing.assert_allclose(
        tr.keypoints, _expected(hand, seq["go"], finger, seq["trans"], seq["betas"]), atol=1e-5
    )
    assert tr.fps == 60.0
    with pytest.raises(FileFormatError, match="PCA"):
        load_mano_sequence(path, hand, pca_components=12)


def test_grab_nested_npz_with_relaxed_mean(tmp_path, hand, seq):
    model = make_model()
    path = tmp_path / "grab.npz"
    rhand = {"params": {"global_orient": seq["go"], "hand_pose": seq["pca"], "transl": seq["trans"]}}
    np.savez(path, rhand=np.array(rhand, dtype=object), framerate=np.array(120.0))  # object array: GRAB style
    raw = read_params(path)
    assert set(raw) == {"rhand", "framerate"}
    tr = load_mano_sequence(path, hand, flat_hand_mean=False)
    finger = seq["pca"] @ model["hands_components"][:24] + model["hands_mean"]
    np.testing.assert_allclose(tr.finger_pose.reshape(F, 45), finger, atol=1e-6)
    np.testing.assert_allclose(
        tr.keypoints, _expected(hand, seq["go"], finger, seq["trans"], np.zeros(10)), atol=1e-5
    )
    with pytest.raises(GshoiError, match="left"):
        load_mano_sequence(path, hand, side="left")


def test_json_48d_pose_and_key_override(tmp_path, hand, seq):
    full = np.concatenate([seq["go"], seq["aa"]], 1)
    path = tmp_path / "seq.json"
    path.write_text(json.dumps({"poses": full.tolist(), "my_t": seq["trans"].tolist()}))
    tr = load_mano_sequence(path, hand, keys={"trans": "my_t"})
    np.testing.assert_allclose(tr.global_orient, seq["go"], atol=1e-6)
    np.testing.assert_allclose(
        tr.keypoints, _expected(hand, seq["go"], seq["aa"], seq["trans"], np.zeros(10)), atol=1e-5
    )


def test_errors(tmp_path, hand, seq):
    path = tmp_path / "bad.npz"
    np.savez(path, global_orient=seq["go"], hand_pose=seq["aa"])
    with pytest.raises(FileFormatError, match="translation"):
        load_mano_sequence(path, hand)
    np.savez(path, global_orient=seq["go"][:3], hand_pose=seq["aa"], transl=seq["trans"])
    with pytest.raises(FileFormatError, match="global_orient"):
        load_mano_sequence(path, hand)
    evil = tmp_path / "evil.pkl"
    with open(evil, "wb") as fh:
        pickle.dump({"hand_pose": print}, fh)  # a global outside the allow-list
    with pytest.raises(UnsafePickleError):
        read_params(evil)
    with pytest.raises(FileFormatError, match="extension"):
        (tmp_path / "x.txt").write_text("1")
        read_params(tmp_path / "x.txt")
