"""Grasp synthesis: contact, penetration (recomputed independently), limits, sequence shape and
smoothness, determinism, the accept callback, and (slow) the real six-direction filter."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
import trimesh

from gshoi.data.families import make_object
from gshoi.data.grasps import GRASP_KINDS, synthesize_grasps
from gshoi.errors import GshoiError
from gshoi.hand.topology import FINGER_JOINTS, FINGERS, PART_OF_JOINT


@pytest.fixture(scope="module")
def can():
    return make_object("can", 0)


@pytest.fixture(scope="module")
def box():
    return make_object("box", 0)


def _skin(hand, track) -> np.ndarray:
    with torch.no_grad():
        out = hand.forward(
            track.pose, torch.as_tensor(track.trans), torch.as_tensor(track.shape), with_vertices=True
        )
    return out.vertices.double().numpy()  # [F, V, 3]


def _signed(mesh: trimesh.Trimesh, pts: np.ndarray) -> np.ndarray:
    """Independent signed distance (> 0 outside): unsigned point-mesh distance, sign from the
    generalised winding number (not the code path of the synthesis' ``igl.signed_distance``)."""
    import igl

    V = np.ascontiguousarray(mesh.vertices, np.float64)
    F = np.ascontiguousarray(mesh.faces, np.int64)
    P = np.ascontiguousarray(pts, np.float64)
    d2, *_ = igl.point_mesh_squared_distance(P, V, F)
    w = np.asarray(igl.winding_number(V, F, P))
    return np.where(w > 0.5, -1.0, 1.0) * np.sqrt(np.asarray(d2))


@pytest.fixture(scope="module")
def can_grasps(hand, can):
    return synthesize_grasps(hand, can, 1, seed=3, kinds=("power",), object_id="can-0000", table=True)


@pytest.fixture(scope="module")
def box_grasps(hand, box):
    return synthesize_grasps(hand, box, 1, seed=1, object_id="box-0000", max_attempts=12)


def _check_grasp(hand, mesh, seq):
    V = _skin(hand, seq.track)
    last = V[-1]
    s = _signed(mesh, last)
    assert -s.min() * 1e3 <= 1.0 + 1e-6, f"hold frame penetrates {-s.min() * 1e3:.2f} mm"
    parts = np.asarray(hand.parts)
    touching = 0
    for f in FINGERS:
        ids = np.isin(parts, [PART_OF_JOINT[k] for k in FINGER_JOINTS[f]])
        touching += bool(s[ids].min() < 2e-3)
    assert touching >= 3
    assert seq.stats["contact_fingers"] == touching


def test_can_grasps_contact_and_penetration(hand, can, can_grasps):
    assert len(can_grasps) == 1
    for seq in can_grasps:
        assert seq.kind in GRASP_KINDS
        _check_grasp(hand, can, seq)


@pytest.mark.slow
@pytest.mark.xfail(
    reason="known limitation: on flat-faced boxes most candidates lack opposing contacts (docs/grasps.md)",
    strict=False,
)
def test_box_grasp_contact_and_penetration(hand, box, box_grasps):
    assert len(box_grasps) == 1
    _check_grasp(hand, box, box_grasps[0])


def test_every_frame_shallow_and_approach_clear(hand, can, can_grasps):
    """Penetration ≤ 1 mm on every frame; the approach frames stay (nearly) outside."""
    for seq in can_grasps:
        V = _skin(hand, seq.track)
        F = V.shape[0]
        s = _signed(can, V[:: max(1, F // 10)].reshape(-1, 3))
        assert -s.min() * 1e3 <= 1.0 + 1e-6
        A = seq.stats["approach_frames"]
        first = _signed(can, V[0])
        assert first.min() > 5e-3, "the pre-grasp should be backed off from the object"
        assert A < F


def test_sequence_layout_and_smoothness(hand, can_grasps):
    for seq in can_grasps:
        tr = seq.track
        assert len(tr) == 40 and tr.fps == 30.0 and tr.object_id == "can-0000"
        kp = tr.keypoints.astype(np.float64)  # [F, 21, 3]
        acc = np.linalg.norm(kp[2:] - 2 * kp[1:-1] + kp[:-2], axis=-1)  # m / frame²
        # a 3–6 cm reach over ~14 frames with smooth easing: peak acceleration below ~1 g
        # (1 cm / frame² = 9 m/s² at 30 fps); the hold is nearly still
        assert acc.max() < 1e-2, acc.max()
        A = seq.stats["approach_frames"]
        assert acc[A:].max() < 5e-4, acc[A:].max()
        hold = kp[seq.stats["approach_frames"] :]
        assert np.linalg.norm(hold - hold[0], axis=-1).max() < 5e-3  # the hold moves only a little


def test_joint_limits(hand, can_grasps):
    lo = hand.limits[..., 0].numpy()
    hi = hand.limits[..., 1].numpy()
    for seq in can_grasps:
        e = hand.pose_to_euler(seq.track.pose.double()).numpy()  # [F, 15, 3]
        assert (e >= lo - 1e-4).all() and (e <= hi + 1e-4).all()


def test_deterministic(hand, can, can_grasps):
    again = synthesize_grasps(hand, can, 1, seed=3, kinds=("power",), object_id="can-0000", table=True)
    assert again[0].kind == can_grasps[0].kind
    np.testing.assert_allclose(again[0].track.keypoints, can_grasps[0].track.keypoints, atol=1e-6)


def test_accept_rejecting_everything(hand, can, caplog):
    calls = []

    def reject(track):
        calls.append(len(track))
        return {"success": False}

    with caplog.at_level(logging.WARNING, logger="gshoi.data.grasps"):
        out = synthesize_grasps(hand, can, 1, seed=3, kinds=("power",), accept=reject, max_attempts=4)
    assert out == []
    assert calls and all(n == 40 for n in calls)
    assert any("only 0 of 1" in r.message for r in caplog.records)


@pytest.mark.slow
def test_accept_result_recorded(hand, can):
    seen = []

    def every_other(track):
        seen.append(track)
        return {"success": len(seen) % 2 == 0, "directions": 1.0}

    out = synthesize_grasps(hand, can, 1, seed=3, kinds=("power",), accept=every_other, max_attempts=8)
    assert len(out) == 1 and len(seen) == 2
    assert out[0].stats["filter"]["success"] is True
    np.testing.assert_allclose(out[0].track.keypoints, seen[1].keypoints)


def test_bad_kind(hand, can):
    with pytest.raises(GshoiError, match="unknown grasp kind"):
        synthesize_grasps(hand, can, 1, seed=0, kinds=("hug",))


@pytest.mark.slow
def test_six_direction_filter_accepts_power_grasp_on_can(hand, can):
    pytest.importorskip("mujoco")
    from sim.grasp_filter import six_direction_filter

    accept = six_direction_filter(can, hand)
    out = synthesize_grasps(hand, can, 1, seed=0, kinds=("power",), accept=accept, max_attempts=6)
    assert len(out) == 1
    res = out[0].stats["filter"]
    assert res["success"] and res["directions"] == 1.0
    assert res["disp_mm"] < 20.0


def test_section_measures_match_analytic_widths(box):
    """The curl-plane section width equals the box's extent along the finger direction, and the
    thickness along −normal its extent along the normal (box 11.8 × 6.8 × 6 cm, from its bounds)."""
    from gshoi.data.grasp_geometry import PlacementSampler

    ext = box.bounds[1] - box.bounds[0]
    ps = PlacementSampler(box)
    top = np.array([0.0, 0.0, box.bounds[1][2]])
    P = np.array([top, top])
    N = np.array([[0.0, 0.0, 1.0]] * 2)
    D = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    W, A, T = ps.measures(P, N, D)
    assert np.allclose(W, ext[:2], atol=4e-3)
    assert np.allclose(A, ext[:2] / 2, atol=3e-3)
    assert np.allclose(T, ext[2], atol=3e-3)


def test_power_placement_prefers_wrappable_section(box):
    """Power placements on the box use the narrow horizontal axis (6.8 cm), never the 11.8 cm one,
    and never a downward face."""
    from gshoi.data.grasp_geometry import PlacementSampler

    ps = PlacementSampler(box)
    no_table = lambda P, N, D: np.full((len(P), 2), 1.0)  # noqa: E731
    for a in range(10):
        pl = ps.choose(np.random.default_rng(a), "power", no_table)
        assert pl is not None and pl.relaxed == 0
        assert pl.width <= 0.075 and pl.normal[2] > -0.3
        assert abs(pl.finger_dir[2]) < 1e-6 or pl.normal[2] > 0.6


def test_hand_stays_above_table(hand, can, can_grasps):
    """With ``table=True`` (objects stand on z = 0): no skin vertex of any frame 1 mm below it."""
    assert abs(can.bounds[0][2]) < 1e-6
    for seq in can_grasps:
        assert _skin(hand, seq.track)[..., 2].min() >= -1e-3
