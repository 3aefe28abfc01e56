"""The MuJoCo grasp synthesizer's parts: antipodal pairs, hull checks, closing without tunnelling."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

pytest.importorskip("mujoco")

from sim.config import load_config
from sim.objects import load_object
from sim.scene import build_scene
from sim.synth.close import close_hand, geom_parts
from sim.synth.pairs import antipodal_pairs
from sim.synth.place import Placement
from sim.synth.synthesize import _state
from sim.synth.templates import GraspTemplate, template


def test_pairs_of_a_sphere_are_diameters_or_horizontal_chords():
    """Rays along −n1 cross a sphere through its centre; those along −n1's horizontal part (within
    the cone) cross it horizontally through its vertical axis: width 2·sqrt(r² − (z − r)²)."""
    r = 0.03
    m = trimesh.creation.icosphere(subdivisions=4, radius=r)
    m.apply_translation([0, 0, r])
    p = antipodal_pairs(m, 400, seed=1, min_z=0.005)
    assert len(p) > 100
    mid = 0.5 * (p.p1 + p.p2)
    chord = np.abs(p.p1[:, 2] - p.p2[:, 2]) < 2e-5  # horizontal (rays start 1e-5 inside the surface)
    diameter = ~chord
    assert diameter.sum() > 100 and chord.sum() > 20
    np.testing.assert_allclose(p.width[diameter], 2 * r, atol=1e-3)
    np.testing.assert_allclose(mid[diameter], np.tile([0, 0, r], (diameter.sum(), 1)), atol=1.5e-3)
    z = mid[chord, 2]
    np.testing.assert_allclose(p.width[chord], 2 * np.sqrt(r**2 - (z - r) ** 2), atol=1e-3)
    np.testing.assert_allclose(mid[chord, :2], 0.0, atol=1.5e-3)
    assert (np.einsum("ij,ij->i", p.n1, p.n2) < -0.4).all()  # within 25° of the axis each: ≥ −cos 50°


def test_pairs_of_a_box_are_its_extents():
    ext = np.array([0.02, 0.05, 0.08])
    m = trimesh.creation.box(extents=ext)
    m.apply_translation([0, 0, ext[2] / 2])
    p = antipodal_pairs(m, 600, seed=0, min_z=0.005)
    # Every pair crosses the box along one axis: its width is that extent.
    d = np.abs(p.width[:, None] - ext[None])
    assert d.min(1).max() < 1e-6
    # Across x and y; never through the bottom face, which rests on the table (z = 0).
    assert set(np.argmin(d, 1)) == {0, 1}
    assert min(p.p1[:, 2].min(), p.p2[:, 2].min()) > 0.005


@pytest.fixture(scope="module")
def hand():
    from gshoi.hand import OpenHand

    return OpenHand()


def _plate_scene(hand, plate: trimesh.Trimesh):
    cfg = load_config()
    return build_scene(hand, load_object(plate, cfg.object), None, cfg)


def _fk(hand, euler: torch.Tensor):
    pose = hand.euler_to_pose(euler[None].float(), torch.zeros(1, 3))
    with torch.no_grad():
        return hand.forward(pose, None, None, with_vertices=True)


def test_closing_finger_stops_at_a_thin_wall(hand):
    """A 3 mm wall across the index's closing sweep. With the wall in place no index skin vertex
    ends beyond its far face inside its footprint (the finger did not pass through); with the
    wall a metre away the same closing carries the fingertip well past that face."""
    from gshoi.hand.poses import named_euler
    from gshoi.hand.topology import FINGER_JOINTS

    fist = named_euler("fist", torch.float64)
    # The wall: on the index tip's closing arc, halfway, across the tip's motion there.
    tip0, tip1 = (_fk(hand, s * fist).keypoints[0, 8].numpy() for s in (0.45, 0.55))
    normal = (tip1 - tip0) / np.linalg.norm(tip1 - tip0)
    centre = _fk(hand, 0.5 * fist).keypoints[0, 8].numpy() + 0.004 * normal
    wall = trimesh.creation.box(extents=[0.003, 0.03, 0.03])  # thin along its x, turned onto the normal
    wall.apply_transform(trimesh.geometry.align_vectors([1.0, 0, 0], normal))
    owner = np.asarray(hand.skin_weights).argmax(1)
    index_skin = np.isin(owner, FINGER_JOINTS["index"])

    def close_with_wall_at(at: np.ndarray):
        mesh = wall.copy()
        mesh.apply_translation(at)
        scene = _plate_scene(hand, mesh)
        t = GraspTemplate("t", "fist", (8,), ("index",), (0.0, 1.0), over_close=0.3)
        zero = torch.zeros(3, dtype=torch.float64)
        pl = Placement(torch.zeros(15, 3, dtype=torch.float64), fist, zero, zero, np.zeros(3), {})
        state = _state(pl.euler_pre, pl.global_orient, pl.trans)
        cl = close_hand(scene, state, t, pl, geom_parts(scene))
        out = _fk(hand, torch.as_tensor(cl.q))
        skin = out.vertices[0].numpy()[index_skin] - centre
        beyond = skin @ normal  # past the wall's centre plane
        lateral = np.linalg.norm(skin - np.outer(beyond, normal), axis=1)
        through = (beyond > 0.0015) & (lateral < 0.012)  # past the far face, within the footprint
        return cl, int(through.sum()), float(np.dot(out.keypoints[0, 8].numpy() - centre, normal))

    cl, through, _ = close_with_wall_at(centre)
    _, _, tip_free = close_with_wall_at(centre + np.array([0.0, 0.0, 1.0]))
    assert tip_free > 0.01  # unobstructed, the tip sweeps past the wall's place
    assert through == 0
    assert "index" in cl.parts


@pytest.fixture(scope="module")
def sphere_sequence(hand):
    from gshoi.data.families import make_object
    from sim.synth.synthesize import synthesize_sim_grasps

    mesh = make_object("sphere", 1)
    seqs = synthesize_sim_grasps(hand, mesh, 1, seed=0, kinds=("power",), max_attempts=12)
    assert seqs, "no power grasp of the sphere in 12 attempts"
    return mesh, seqs[0]


@pytest.mark.slow
def test_sequence_phases_motion_and_world_continuity(hand, sphere_sequence):
    """The track has every phase in order, the object is still until the move and then rises
    10-15 cm, and the hand in the world (object pose x hand in the object frame) moves smoothly
    across the hold/move boundary (no jump from re-anchoring the settled object)."""
    from gshoi.data.track import PHASES

    _, seq = sphere_sequence
    tr = seq.track
    assert tr.phase is not None and list(np.unique(tr.phase)) == [0, 1, 2, 3]
    assert (np.diff(tr.phase) >= 0).all()
    move = tr.phase == PHASES.index("move")
    assert np.abs(tr.object_trans[~move]).max() == 0 and np.abs(tr.object_rot[~move]).max() == 0
    rise = tr.object_trans[move][-1, 2]
    assert 0.09 < rise < 0.16
    world = tr.world_keypoints()
    step = np.linalg.norm(world[1:, 0] - world[:-1, 0], axis=1)  # wrist, per frame
    boundary = int(np.flatnonzero(move)[0])
    assert step[boundary - 1] < 0.004  # first move frame: at most a few mm (rest to min-jerk start)
    assert step.max() < 0.02
    assert seq.stats["drift_mm"] < 10.0


@pytest.mark.slow
def test_sequence_skin_stays_out_of_the_object(hand, sphere_sequence):
    """Every frame's skin, in the object frame, penetrates the object by at most ~1 mm."""
    from gshoi.mesh import MeshSDF

    mesh, seq = sphere_sequence
    tr = seq.track
    with torch.no_grad():
        out = hand.forward(tr.pose, torch.as_tensor(tr.trans), torch.as_tensor(tr.shape), with_vertices=True)
    sdf = MeshSDF.of(mesh)
    depth = -np.array([sdf.distance(v).min() for v in out.vertices.numpy()[::3]])
    assert depth.max() < 1.6e-3  # the grasp frame <= 1 mm; the carried frames move with the hand


def test_line_distance_is_the_perpendicular_distance():
    from sim.synth.synthesize import _line_distance

    a = np.array([[0.0, 0, 0], [1.0, 1, 0], [0.0, 0, 5]])
    b = np.array([[1.0, 0, 0], [1.0, 3, 0], [0.0, 0, 7]])
    x = np.array([2.0, 0.5, 0.0])
    # Lines: the x axis, x = 1 in the z = 0 plane (along y), the z axis.
    np.testing.assert_allclose(_line_distance(x, a, b), [0.5, 1.0, np.hypot(2.0, 0.5)])


@pytest.mark.slow
def test_pinch_pads_land_on_the_pair(hand):
    """A pinch on a lying cylinder (r = 16 mm): closed in MuJoCo, the thumb and index tips end
    within 15 mm of the pair's two points (the keypoints sit about 7 mm inside the pad skin).
    Without the ramp-path mapping and the stop at contact they ended 50-100 mm along the axis."""
    from sim.synth.synthesize import SimGrasper, _state

    mesh = trimesh.creation.cylinder(radius=0.016, height=0.17, sections=48)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    mesh.apply_translation([0, 0, 0.016])
    g = SimGrasper(hand, mesh)
    t = template("pinch")
    pairs = g.pairs[t.section]
    near = np.flatnonzero((np.abs(pairs.p1[:, 0]) < 0.03) & (pairs.width > 0.025))
    rng = np.random.default_rng(0)
    landed = 0
    for i in near[:10]:
        for pl in g.placer.place_all(t, pairs, int(i), rng, limit=1):
            st = _state(pl.euler_pre, pl.global_orient, pl.trans)
            cl = close_hand(g.scene, st, t, pl, g.parts)
            with torch.no_grad():
                kp = hand.forward(g.pose(cl.q, pl.global_orient)[None], pl.trans[None], g.shape).keypoints[0]
            if not {"thumb", "index"} <= cl.parts:
                continue  # a pad missed (an attempt's ``contacts`` outcome)
            d1 = np.linalg.norm(kp[4].numpy() - pairs.p1[i])
            d2 = np.linalg.norm(kp[8].numpy() - pairs.p2[i])
            assert max(d1, d2) < 0.015, (d1, d2)
            landed += 1
    assert landed >= 2


@pytest.mark.slow
@pytest.mark.parametrize("family", ["cup", "wine_glass"])
def test_thin_walled_objects_yield_accepted_grasps(hand, family):
    """Cups and wine glasses (2-3 mm walls) give power grasps that pass the settle-then-test
    six-direction criterion, with the skin out of the thin wall (<= 1 mm at the grasp frame)."""
    from gshoi.data.families import make_object
    from sim.synth.synthesize import synthesize_sim_grasps

    mesh = make_object(family, 1)
    seqs = synthesize_sim_grasps(hand, mesh, 1, seed=0, kinds=("power",), max_attempts=8)
    assert seqs, f"no accepted power grasp of {family} in 8 attempts"
    assert seqs[0].stats["max_penetration_mm"] <= 1.0
    assert seqs[0].track.phase is not None


def test_kinds_without_pairs_leave_the_rotation(monkeypatch):
    """A kind that finds no pair of its width (no_pair, whatever the seed) is tried once and then
    dropped; its attempt does not count towards max_attempts, the other kinds keep rotating."""
    from sim.synth import synthesize as ss

    calls: list[str] = []

    class Fake:
        def __init__(self, *a, **kw):
            pass

        def attempt(self, kind, rng, **kw):
            calls.append(kind)
            if kind == "pinch":
                return None, "no_pair", {}
            return None, "stability", {}

    monkeypatch.setattr(ss, "SimGrasper", Fake)
    out = ss.synthesize_sim_grasps(None, None, 2, seed=0, kinds=("power", "pinch", "hook"), max_attempts=5)
    assert out == []
    assert calls == ["power", "pinch", "hook", "power", "hook", "power"]


def test_tripod_pads_must_sit_on_the_pair_faces(hand):
    """A tripod whose thumb and two finger pads lie on a box's opposite side faces passes; the same
    pads turned 60° about the pair axis put the index over the top face (nearest surface facing
    up, 23 mm away) and the placement is dropped."""
    from scipy.spatial.transform import Rotation

    from sim.synth.place import Placer

    box = trimesh.creation.box(extents=(0.04, 0.06, 0.06))
    box.apply_translation([0, 0, 0.03])  # side faces y = ±0.03, top z = 0.06
    placer = Placer(hand, box, torch.zeros(hand.shape_dim), collide=lambda *a: None)
    kp = np.zeros((21, 3))
    kp[4] = (0.0, -0.037, 0.0)  # thumb tip, 7 mm outside the −y face
    kp[8] = (0.0, 0.037, 0.012)  # index tip
    kp[12] = (0.0, 0.037, -0.012)  # middle tip
    R = np.stack([np.eye(3), Rotation.from_euler("x", 60, degrees=True).as_matrix()])
    trans = np.array([[0.0, 0.0, 0.03], [0.0, 0.0, 0.045]])
    ok = placer._pads_on_faces(
        template("precision"), kp, R, trans, np.array([0.0, -1, 0]), np.array([0.0, 1, 0])
    )
    assert ok.tolist() == [True, False]
