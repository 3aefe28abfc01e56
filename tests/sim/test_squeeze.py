"""The grip's squeeze (``sim/squeeze.py``): the force balance, and both modes on the constructed can grasp."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from gshoi.data.shapes import make_shape
from gshoi.data.track import PoseTrack
from gshoi.errors import GshoiError
from gshoi.hand.topology import MANO_JOINT_NAMES
from sim.config import load_config
from sim.constructed_grasp import side_grasp
from sim.scene import build_scene, frame_states
from sim.squeeze import (
    FINGER_OF_ROW,
    FINGER_ROWS,
    _finger_contacts,
    _row_of_body,
    balanced_forces,
    check_mode,
    squeeze_offsets,
)


def _net(normals, forces):
    return (np.asarray(normals) * np.asarray(forces)[:, None]).sum(0)


def test_two_opposed_fingers_press_equally():
    f = balanced_forces(np.array([[1.0, 0, 0], [-1.0, 0, 0]]), np.zeros((0, 3)), 3.0)
    np.testing.assert_allclose(f, [3.0, 3.0], atol=1e-6)


def test_thumb_against_two_fingers_presses_as_hard_as_both():
    """Thumb +x against index and middle −x: zero net force needs f_thumb = f_index + f_middle;
    with a mean of 3 N that is 4.5 N against 2.25 N each (the equal-share pull bends it a little)."""
    normals = np.array([[1.0, 0, 0], [-1.0, 0, 0], [-1.0, 0, 0]])
    f = balanced_forces(normals, np.zeros((0, 3)), 3.0)
    assert f.mean() == pytest.approx(3.0, rel=0.02)
    np.testing.assert_allclose(f, [4.5, 2.25, 2.25], atol=0.15)
    assert abs(f[1] - f[2]) < 1e-6
    assert np.linalg.norm(_net(normals, f)) < 0.1 * 3.0


def test_a_lone_finger_is_held_by_the_palm_and_keeps_a_floor():
    """One finger pressing against the palm's contact: the palm pushes back, the finger keeps
    the mean force; two fingers on the same side with nothing opposite press the floor only."""
    f = balanced_forces(np.array([[1.0, 0, 0]]), np.array([[-1.0, 0, 0]]), 3.0)
    np.testing.assert_allclose(f, [3.0], atol=1e-6)
    same_side = np.array([[1.0, 0, 0], [1.0, 0, 0]])
    f = balanced_forces(same_side, np.zeros((0, 3)), 2.0)
    assert np.all(f >= 0.25 * 2.0 - 1e-9)


def test_finger_rows_name_their_fingers():
    for finger, rows in FINGER_ROWS.items():
        assert [MANO_JOINT_NAMES[r + 1].split("_")[0] for r in rows] == [finger] * 3
    assert sorted(r for rows in FINGER_ROWS.values() for r in rows) == list(range(15))


def test_unknown_mode_is_refused():
    with pytest.raises(GshoiError, match=r"hand\.squeeze must be one of"):
        check_mode("harder")


@pytest.fixture(scope="module")
def can(tmp_path_factory, hand, mujoco):
    mesh = make_shape("cylinder")
    cfg = load_config(overrides={"object": {"cache_dir": str(tmp_path_factory.mktemp("hulls"))}})
    pose, trans = side_grasp(hand, mesh, approach="+x")
    track = PoseTrack.from_pose(hand, pose[None], trans[None], object_id="cylinder")
    scene = build_scene(hand, mesh, track.shape, cfg)
    state = frame_states(hand, pose[None], torch.as_tensor(trans)[None], track.shape)[0]
    return scene, state


def _at_frame(scene, state, mujoco):
    data = mujoco.MjData(scene.model)
    data.qpos[scene.hand_qadr.ravel()] = np.asarray(state.q, np.float64).ravel()
    a = scene.object_qadr
    data.qpos[a : a + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    data.mocap_pos[scene.palm_mocap] = state.palm_pos
    data.mocap_quat[scene.palm_mocap] = state.palm_quat
    mujoco.mj_forward(scene.model, data)
    return data


def test_flexion_mode_closes_every_flexion_hinge(can, mujoco):
    scene, state = can
    scene = copy.copy(scene)
    scene.config = copy.deepcopy(scene.config)
    scene.config.hand.squeeze = "flexion"
    out = squeeze_offsets(scene, _at_frame(scene, state, mujoco), np.asarray(state.q))
    expect = np.zeros((15, 3))
    expect[:, 2] = scene.config.hand.squeeze_rad
    np.testing.assert_array_equal(out, expect)


def test_contact_mode_presses_the_pads_into_the_object(can, mujoco):
    """Every finger in reach gets an offset whose first-order pad motion J·dq points into the
    object at its contacts (positive work along the hand → object normals); fingers out of
    reach keep their pose; the hand geoms' margins are restored."""
    scene, state = can
    assert scene.config.hand.squeeze == "contact"
    data = _at_frame(scene, state, mujoco)
    margins = scene.model.geom_margin.copy()
    out = squeeze_offsets(scene, data, np.asarray(state.q))
    np.testing.assert_array_equal(scene.model.geom_margin, margins)
    assert np.all(np.abs(out) <= scene.config.hand.squeeze_max_rad + 1e-12)
    contacts = _finger_contacts(scene, data, 1e-3 * scene.config.hand.squeeze_reach_mm)
    rows = _row_of_body(scene)
    touching = {FINGER_OF_ROW[rows[b]] for b, _p, _n in contacts if b in rows}
    assert len(touching) >= 3  # the constructed power grasp: thumb and fingers on the can
    m = scene.model
    dof = m.jnt_dofadr[scene.hand_jnt]
    dq = np.zeros(m.nv)
    dq[dof.ravel()] = out.ravel()
    jacp = np.zeros((3, m.nv))
    for finger in FINGER_ROWS:
        r = list(FINGER_ROWS[finger])
        if finger not in touching:
            np.testing.assert_array_equal(out[r], 0.0)
            continue
        assert np.abs(out[r]).max() > 1e-4
        work = []
        for b, p, n in contacts:
            if b in rows and FINGER_OF_ROW[rows[b]] == finger:
                mujoco.mj_jac(m, data, jacp, None, p, b)
                work.append(float(n @ (jacp @ dq)))
        assert np.mean(work) > 0.0, finger


def test_contact_squeeze_moves_the_can_less_than_flexion(can, mujoco):
    """Gravity off, the grip alone: pressing along the normals shoves the can less than curling
    every flexion hinge (which drags the pads across the surface)."""
    from sim.stability import settle

    scene, state = can
    moved = {}
    for mode in ("flexion", "contact"):
        sc = copy.copy(scene)
        sc.config = copy.deepcopy(scene.config)
        sc.config.hand.squeeze = mode
        r = settle(sc, state, mujoco.MjData(sc.model))
        assert r["finite"] and r["contact"]
        moved[mode] = r["settle_disp_mm"]
    assert moved["contact"] < moved["flexion"]
