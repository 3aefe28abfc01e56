"""MuJoCo scene building: kinematics, skin-sized geometry, contact filtering, objects, config."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import trimesh
from helpers import random_euler
from synthetic_mano import make_model

from gshoi.data.shapes import BASIC_SHAPES, make_shape
from gshoi.errors import FileFormatError, GshoiError
from gshoi.hand import OpenHand, named_pose
from gshoi.hand.topology import MANO_JOINT_NAMES
from gshoi.mesh import winding_number
from sim.config import SimConfig, load_config
from sim.constants import DEFAULT_CONFIG
from sim.constructed_grasp import side_grasp
from sim.objects import cache_key, decompose, is_convex, load_object
from sim.penetration import hand_object_contacts, intersection_volume
from sim.scene import apply_frame, build_scene, frame_states, hand_geometry

# MuJoCo and CoACD come as the ``mujoco`` and ``coacd`` fixtures (tests/sim/conftest.py): the tests
# that need neither (config, capsule sizes, voxel intersection volume) run without them.

#: Quick CoACD settings: tests must not spend the default's time on decompositions.
QUICK_COACD = {
    "resolution": 300,
    "mcts_iterations": 30,
    "mcts_nodes": 10,
    "preprocess_resolution": 30,
    "max_convex_hull": 12,
}


def quick_config(cache_dir) -> SimConfig:
    return load_config(overrides={"object": {"cache_dir": str(cache_dir), "coacd": QUICK_COACD}})


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("hulls")


def _random_poses(hand, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    euler = random_euler(hand, n, g, torch.float64)
    go = torch.randn(n, 3, generator=g, dtype=torch.float64)
    trans = 0.1 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    return hand.euler_to_pose(euler, go), trans


def _body_frames(scene, data) -> np.ndarray:
    import mujoco

    out = []
    for k in range(16):
        name = "hand_" + ("wrist" if k == 0 else MANO_JOINT_NAMES[k])
        b = mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, name)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = data.xmat[b].reshape(3, 3), data.xpos[b]
        out.append(T)
    return np.stack(out)


@pytest.mark.parametrize("side", ["right", "left"])
def test_joint_angles_reproduce_the_hand_models_bone_frames(side, cache, mujoco):
    """MuJoCo's kinematic tree with qpos = the pose's Euler angles gives OpenHand's posed frames."""
    hand = OpenHand(side=side)
    scene = build_scene(hand, "shape:box", config=quick_config(cache))
    data = mujoco.MjData(scene.model)
    pose, trans = _random_poses(hand, 4, seed=3)
    frames = hand.forward(pose, trans).frames.numpy()
    for f, state in enumerate(frame_states(hand, pose, trans)):
        apply_frame(scene, data, state)
        np.testing.assert_allclose(_body_frames(scene, data), frames[f], atol=2e-6)


def test_mano_hand_builds_and_matches_its_frames(cache, mujoco):
    """The scene is built from the HandModel interface alone: a (synthetic) MANO model works too."""
    from gshoi.hand.mano import ManoHand

    hand = ManoHand.from_dict(make_model(seed=2))
    shape = torch.linspace(-1.0, 1.0, 10)
    scene = build_scene(hand, "shape:box", shape=shape.numpy(), config=quick_config(cache))
    data = mujoco.MjData(scene.model)
    pose, trans = _random_poses(hand, 2, seed=5)
    frames = hand.forward(pose, trans, shape.double()).frames.numpy()
    for f, state in enumerate(frame_states(hand, pose, trans, shape.numpy())):
        apply_frame(scene, data, state)
        np.testing.assert_allclose(_body_frames(scene, data), frames[f], atol=2e-6)


def test_capsules_follow_the_skin(hand):
    """Finger capsules sized from the skin: the skin vertices of each segment lie near its capsule surface."""
    geo = hand_geometry(hand)
    out = hand.forward(torch.zeros(1, 16, 3), with_vertices=True)
    frames, verts = out.frames[0].double().numpy(), out.vertices[0].double().numpy()
    owner = hand.skin_weights.numpy().argmax(1)
    for k, cap in geo.capsules.items():
        R, t = frames[k, :3, :3], frames[k, :3, 3]
        local = (verts[owner == k] - t) @ R
        ab = cap.b - cap.a
        s = np.clip((local - cap.a) @ ab / (ab @ ab), 0.0, 1.0)
        gap = np.linalg.norm(local - (cap.a + s[:, None] * ab), axis=1) - cap.radius
        # Unbiased (the capsule surface runs through the middle of the skin) and close to it
        # (the skin is a flattened, tapered tube with knuckles and webbing, not a capsule).
        assert abs(np.median(gap)) < 0.6e-3, MANO_JOINT_NAMES[k]
        assert np.median(np.abs(gap)) < 2.0e-3, MANO_JOINT_NAMES[k]
        assert 4e-3 < cap.radius < 15e-3, MANO_JOINT_NAMES[k]
    # The finger's radii taper from proximal to distal, as the skin does.
    for finger in ((1, 2, 3), (4, 5, 6), (10, 11, 12), (7, 8, 9)):
        r = [geo.capsules[k].radius for k in finger]
        assert r[0] > r[1] > r[2]


def test_no_hand_hand_contacts_but_hand_object_contacts(hand, cache, mujoco):
    """A fist (fingers pressed on the palm) makes no hand–hand contact; a hand inside the box touches it."""
    scene = build_scene(hand, "shape:box", config=quick_config(cache))
    data = mujoco.MjData(scene.model)
    fist = named_pose(hand, "fist")[None]
    far = torch.tensor([[0.5, 0.5, 0.5]])
    apply_frame(scene, data, frame_states(hand, fist, far)[0])
    geo = hand_geometry(hand)
    assert any(c.radius > 0 for c in geo.capsules.values())
    assert data.ncon == 0
    inside = torch.tensor([[-0.03, 0.0, 0.06]])  # wrist inside the box: the palm overlaps it
    apply_frame(scene, data, frame_states(hand, named_pose(hand, "open")[None], inside)[0])
    contacts = hand_object_contacts(scene, data)
    assert contacts and data.ncon == len(contacts)
    assert all(d < 0 for _, _, d in contacts)


@pytest.mark.usefixtures("mujoco")
def test_box_mass_and_inertia_are_analytic(hand, cache):
    cfg = quick_config(cache)
    scene = build_scene(hand, "shape:box", config=cfg)
    m = scene.model
    body = scene.object_body
    a, b, c = 0.09, 0.06, 0.12
    mass = a * b * c * cfg.object.density
    assert m.body_mass[body] == pytest.approx(mass, rel=1e-6)
    expected = sorted(mass / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b]))
    assert sorted(m.body_inertia[body]) == pytest.approx(expected, rel=1e-5)
    np.testing.assert_allclose(m.body_ipos[body], [0.0, 0.0, c / 2], atol=1e-9)
    assert scene.object_info["hulls"] == 1 and scene.object_info["convex"]


def _l_shape() -> trimesh.Trimesh:
    """A concave L-shaped block (two 20 mm-thick bars), 40 cm³."""
    from manifold3d import Manifold

    m = (Manifold.cube((0.06, 0.02, 0.02)) + Manifold.cube((0.02, 0.02, 0.06))).to_mesh()
    return trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts))


@pytest.mark.usefixtures("coacd")
def test_hull_cache_next_to_mesh_and_keyed_by_settings(tmp_path):
    mesh = _l_shape()
    path = tmp_path / "ell.obj"
    mesh.export(path)
    cfg = load_config(overrides={"object": {"coacd": QUICK_COACD}}).object
    first = load_object(path, cfg)
    assert first.cache_path.parent == tmp_path and first.cache_path.exists()
    assert not first.from_cache and not first.convex and len(first.hulls) >= 2
    assert first.mass == pytest.approx(4e-5 * cfg.density, rel=1e-6)
    again = load_object(path, cfg)
    assert again.from_cache and again.cache_path == first.cache_path
    for (v1, f1), (v2, f2) in zip(first.hulls, again.hulls, strict=True):
        np.testing.assert_array_equal(v1, v2)
        np.testing.assert_array_equal(f1, f2)
    other = dataclasses.replace(cfg, coacd=dataclasses.replace(cfg.coacd, threshold=0.1))
    assert cache_key(mesh, other) != cache_key(mesh, cfg) == cache_key(mesh.copy(), cfg)
    moved = mesh.copy()
    moved.apply_translation([1e-4, 0.0, 0.0])
    assert cache_key(moved, cfg) != cache_key(mesh, cfg)
    # The pieces cover the solid and leave the notch of the L empty.
    rng = np.random.default_rng(0)
    pts = rng.uniform(*mesh.bounds, size=(4000, 3))
    solid = winding_number(mesh.vertices, mesh.faces, pts) > 0.5
    covered = np.zeros(len(pts), bool)
    for v, _f in first.hulls:
        hull = trimesh.Trimesh(v).convex_hull
        covered |= winding_number(hull.vertices, hull.faces, pts) > 0.5
    assert covered[solid].mean() > 0.97
    assert covered[~solid].mean() < 0.05


@pytest.mark.usefixtures("coacd")
def test_coacd_with_a_fixed_seed_is_deterministic():
    cfg = load_config(overrides={"object": {"coacd": QUICK_COACD}}).object
    a, _ = decompose(_l_shape(), cfg)
    b, _ = decompose(_l_shape(), cfg)
    assert len(a) == len(b)
    for (v1, _), (v2, _) in zip(a, b, strict=True):
        np.testing.assert_array_equal(v1, v2)


@pytest.mark.parametrize("name", BASIC_SHAPES)
def test_every_builtin_object_loads_steps_one_second_and_stays_finite(name, hand, cache, mujoco, request):
    """A hand resting against each built-in object; 1 s of simulation stays finite and bounded."""
    cfg = quick_config(cache)
    mesh = make_shape(name)
    if not is_convex(mesh, cfg.object.convex_tolerance):
        request.getfixturevalue("coacd")  # a non-convex object is decomposed by CoACD
    scene = build_scene(hand, mesh, config=cfg)
    pose, trans = side_grasp(hand, mesh, rounds=0)  # palm placed on the object, fingers not fitted
    state = frame_states(hand, pose[None], trans[None])[0]
    data = mujoco.MjData(scene.model)
    apply_frame(scene, data, state)
    steps = round(1.0 / scene.model.opt.timestep)
    for _ in range(steps):
        mujoco.mj_step(scene.model, data)
    assert data.time == pytest.approx(1.0)
    assert np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
    dof = scene.model.jnt_dofadr[scene.model.body_jntadr[scene.object_body]]
    speed = np.linalg.norm(data.qvel[dof : dof + 3])
    assert speed < 2 * cfg.stability.gravity * 1.0  # never faster than twice free fall: no explosion


def test_config_file_matches_defaults_and_rejects_unknown_keys(tmp_path):
    assert DEFAULT_CONFIG.exists()
    assert load_config(DEFAULT_CONFIG).to_dict() == SimConfig().to_dict()
    bad = tmp_path / "bad.yaml"
    bad.write_text("physics:\n  timestepp: 0.001\n")
    with pytest.raises(FileFormatError, match="timestepp"):
        load_config(bad)
    with pytest.raises(GshoiError):
        load_config(tmp_path / "missing.yaml")
    cfg = load_config(overrides={"stability": {"duration_s": 0.25}, "physics": {"solref": [0.01, 1]}})
    assert cfg.stability.duration_s == 0.25 and cfg.physics.solref == (0.01, 1.0)


def test_intersection_volume_of_two_boxes_is_analytic():
    """Two 20 mm cubes overlapping by 10 mm along x share 4 cm³."""
    a = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    b = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    b.apply_translation([0.01, 0.0033, -0.0017])  # off the voxel grid on purpose
    expected = 0.01 * (0.02 - 0.0033) * (0.02 - 0.0017)
    iv = intersection_volume(b.vertices, b.faces, a.vertices, a.faces, pitch=0.0005)
    assert iv == pytest.approx(expected, rel=0.03)
    far = b.copy()
    far.apply_translation([0.05, 0.0, 0.0])
    assert intersection_volume(far.vertices, far.faces, a.vertices, a.faces, pitch=0.001) == 0.0
    assert math.isclose(
        intersection_volume(a.vertices, a.faces, a.vertices, a.faces, pitch=0.001), 8e-6, rel_tol=1e-6
    )
