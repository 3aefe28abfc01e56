"""Training pairs (gshoi.reprs.pairs): the features of the noisy window and of the clean answer
in the noisy window's context, from the dataset's own noise models, reproducibly."""

from __future__ import annotations

import pytest
import torch
from helpers import tiny_hand_dataset

from gshoi.errors import GshoiError
from gshoi.reprs import get_representation, window_starts
from gshoi.reprs.pairs import build_pairs, training_pairs, validation_sequences

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def test_pairs_hold_the_noisy_features_and_the_clean_answer_in_the_noisy_context(tmp_path, hand):
    from gshoi.data.dataset import Dataset

    tiny_hand_dataset(tmp_path, hand)
    rep = get_representation("anchor", n_anchors=6)
    sids = ["s0", "s1"]
    p = build_pairs(
        tmp_path, sids, rep, noise=("tracker",), corruptions=3, window=8, stride=3, progress=False
    )
    n = len(sids) * 3 * len(window_starts(14, 8, 3))
    assert p["cond"].shape == (n, 8, 21, 6, 4) and p["joints"].shape == p["noisy"].shape == (n, 8, 21, 3)
    ds = Dataset.open(tmp_path)
    for i in (0, n // 2, n - 1):
        sid, s = sids[int(p["sequence"][i])], int(p["start"][i])
        clean = torch.as_tensor(ds.load_track(sid, "gt").keypoints, dtype=torch.float32)[s : s + 8]
        torch.testing.assert_close(p["joints"][i], clean)
        g = ds.object_gaussians(ds.object_of(sid)).to(dtype=torch.float32)
        ctx = rep.context(p["noisy"][i], g, anchor_idx=p["anchor_idx"][i])
        torch.testing.assert_close(rep.encode(p["noisy"][i], ctx), p["cond"][i])  # as at inference
    t = training_pairs(p)
    torch.testing.assert_close(p["noisy"] + t["x"], p["joints"])  # the correction takes noisy to clean
    assert t["cond"] is p["cond"]
    err = (p["noisy"] - p["joints"]).norm(dim=-1).mean(dim=(1, 2)) * 1e3  # mm per pair
    assert float(err.min()) > 1.0  # every window is corrupted
    first = p["noisy"][(p["sequence"] == 0) & (p["start"] == 0)]  # the 3 corruptions of one window
    assert not torch.equal(first[0], first[1]) and not torch.equal(first[1], first[2])
    again = build_pairs(
        tmp_path, sids, rep, noise=("tracker",), corruptions=3, window=8, stride=3, progress=False
    )
    assert torch.equal(again["cond"], p["cond"])  # reproducible (and read from the cache)
    other = build_pairs(tmp_path, sids, rep, noise=("tracker",), corruptions=3, window=8, stride=3, seed=5,
                        progress=False)  # fmt: skip
    assert not torch.equal(other["noisy"], p["noisy"])
    with pytest.raises(GshoiError, match="no 'paper' noise model"):
        build_pairs(tmp_path, sids, rep, noise=("paper",), corruptions=1, window=8, progress=False)


def test_validation_holds_out_whole_objects(tmp_path, hand):
    from gshoi.data.dataset import Dataset

    tiny_hand_dataset(tmp_path, hand)
    ds = Dataset.open(tmp_path)
    train, val = validation_sequences(ds, 0.25)
    assert len(val) == 1 and set(train) | set(val) == {f"s{i}" for i in range(4)}
    assert not {ds.object_of(s) for s in train} & {ds.object_of(s) for s in val}
    assert validation_sequences(ds, 0.25) == (train, val)  # deterministic
    assert validation_sequences(ds, 0.0) == (ds.sequences("train"), [])
    assert len(validation_sequences(ds, 0.9)[0]) == 1  # at least one object stays in train
    with pytest.raises(GshoiError, match="fraction"):
        validation_sequences(ds, 1.0)


def test_load_pair_data_fractions_and_record(tmp_path, hand):
    from gshoi.reprs.pairs import load_pair_data

    tiny_hand_dataset(tmp_path, hand)
    kw = dict(noise=("tracker",), corruptions=2, window=8, stride=6, val_fraction=0.25, progress=False)
    train, val, rc = load_pair_data(tmp_path, "anchor", **kw)
    assert len(rc["pairs"]["train_sequences"]) == 3 and len(rc["pairs"]["val_sequences"]) == 1
    assert train["x"].shape[:3] == train["cond"].shape[:3] and train["x"].shape[-1] == 3
    assert val["cond"].shape[0] == 1 * 2 * len(window_starts(14, 8, 6))  # val: max(2, K // 2) corruptions
    part, val2, rc2 = load_pair_data(tmp_path, "anchor", train_fraction=0.34, **kw)
    assert len(rc2["pairs"]["train_sequences"]) == 1 and torch.equal(val2["cond"], val["cond"])
    assert part["cond"].shape[0] == train["cond"].shape[0] // 3
    assert set(rc2["pairs"]["train_sequences"]) < set(rc["pairs"]["train_sequences"])
    with pytest.raises(GshoiError, match="training fraction"):
        load_pair_data(tmp_path, "anchor", train_fraction=0.0, **kw)


def test_prefit_pairs_hold_the_pose_fit_of_the_noisy_track(tmp_path, hand):
    tiny_hand_dataset(tmp_path, hand)
    rep = get_representation("anchor", n_anchors=6)
    kw = dict(noise=("tracker",), corruptions=1, window=14, stride=14, progress=False)
    raw = build_pairs(tmp_path, ["s0"], rep, **kw)
    pre = {"trans": 30.0, "rot": 10.0, "fingers": 10.0, "order": 2, "iterations": 10}
    fitted = build_pairs(tmp_path, ["s0"], rep, prefit=pre, **kw)
    assert torch.equal(raw["joints"], fitted["joints"]) and not torch.allclose(raw["noisy"], fitted["noisy"])

    def jitter(kp):  # mean keypoint acceleration
        return float((kp[:, 2:] - 2 * kp[:, 1:-1] + kp[:, :-2]).norm(dim=-1).mean())

    assert jitter(fitted["noisy"]) < 0.5 * jitter(raw["noisy"])  # the fit smooths the noise


def test_clean_pairs_ask_for_no_correction_and_leave_the_other_draws_alone(tmp_path, hand):
    tiny_hand_dataset(tmp_path, hand)
    rep = get_representation("anchor", n_anchors=6)
    kw = dict(window=8, stride=3, progress=False)
    mixed = build_pairs(tmp_path, ["s0"], rep, noise=("tracker", "clean"), corruptions=4, **kw)
    only = build_pairs(tmp_path, ["s0"], rep, noise=("tracker",), corruptions=4, **kw)
    for k in range(4):
        m, o = mixed["corruption"] == k, only["corruption"] == k
        if k % 2:  # the clean copies: the input is the answer, the correction is zero
            torch.testing.assert_close(mixed["noisy"][m], mixed["joints"][m], rtol=0, atol=0)
            assert float(training_pairs(mixed)["x"][m].abs().max()) == 0.0
        else:  # corruption k draws the same noise in both lists
            assert torch.equal(mixed["noisy"][m], only["noisy"][o])
            assert float((mixed["noisy"][m] - mixed["joints"][m]).abs().max()) > 1e-3
    with pytest.raises(GshoiError, match=r"unknown noise kind 'dirty'.*clean"):
        build_pairs(tmp_path, ["s0"], rep, noise=("dirty",), corruptions=1, **kw)
