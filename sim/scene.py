"""MuJoCo hand–object scenes built with ``MjSpec``.

The hand (any :class:`~gshoi.hand.base.HandModel`, with its shape) becomes a tree of bodies
following the MANO topology. Every body frame is the hand's bone-local frame (x along the
bone, y towards the palm, z the flexion axis), so each finger joint is three hinges about
the body's x, y and z axes applied in that order: exactly the hand's intrinsic
``Rx(twist) · Ry(abduction) · Rz(flexion)`` Euler angles, which become the joint angles.
Geometry is sized from the skin: one capsule per finger segment (axis through the centre
of its cross-sections, radius a percentile of the skin's distance to that axis, the
distal capsule ending at the fingertip's skin), and the convex hull of the palm's skin.
The palm is a mocap body placed at the frame's wrist pose; position actuators hold every
hinge at its pose angle (flexion targets ``squeeze_rad`` further closed, the grip a
holding hand applies). Hand geoms never collide with each other (contype/conaffinity).

The object is a free body made of its convex pieces (:mod:`sim.objects`), with mass and
inertia of the watertight mesh. The object frame is the world frame at the start.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from gshoi.errors import GshoiError, require
from sim import constants as C
from sim.config import HandConfig, SimConfig, load_config
from sim.squeeze import squeeze_offsets

if TYPE_CHECKING:
    from sim.objects import ObjectAsset

# Worker processes unpickle a Scene and run apply_frame without torch: the hand topology
# (whose package imports torch) and trimesh are imported inside the functions that build.
NUM_JOINTS = 16

log = logging.getLogger(__name__)

AXES = ("twist", "abduction", "flexion")
#: Distal segments (whose capsule ends at the fingertip skin): index/middle/pinky/ring DIP, thumb IP.
DISTAL_JOINTS = (3, 6, 9, 12, 15)


def joint_kind(k: int) -> str:
    """Gain table key of MANO joint k (1…15): mcp/pip/dip or thumb_cmc/thumb_mcp/thumb_ip."""
    from gshoi.hand.topology import MANO_JOINT_NAMES

    finger, kind = MANO_JOINT_NAMES[k].split("_")
    return f"thumb_{kind}" if finger == "thumb" else kind


@dataclass
class Capsule:
    """A capsule in its bone-local frame: segment a → b (m), radius r (m)."""

    a: np.ndarray  # [3]
    b: np.ndarray  # [3]
    radius: float


@dataclass
class HandGeometry:
    """Pose-independent collision geometry and kinematic tree of one hand at one shape."""

    rel: np.ndarray  # [16, 4, 4] rest transform of body k in its parent's frame (k = 0: identity)
    capsules: dict[int, Capsule]  # joints 1…15
    palm_vertices: np.ndarray  # [P, 3] palm skin in the wrist frame
    palm_pieces: list[np.ndarray]  # vertex sets [n, 3] (wrist frame) whose hulls collide
    limits: np.ndarray  # [15, 3, 2] Euler limits (rad)
    side: str


@dataclass
class FrameState:
    """One frame of a pose track, as the scene needs it."""

    palm_pos: np.ndarray  # [3] wrist position (world = object frame)
    palm_quat: np.ndarray  # [4] wrist frame orientation (w, x, y, z)
    q: np.ndarray  # [15, 3] bone-local Euler angles (twist, abduction, flexion)
    skin: np.ndarray  # [V, 3] posed skin vertices (for the intersection volume)


@dataclass
class Scene:
    """A compiled model plus the indices the evaluation needs."""

    model: object  # mujoco.MjModel
    config: SimConfig
    object_info: dict
    hand_faces: np.ndarray  # [F, 3] skin triangles (for the intersection volume)
    object_vertices: np.ndarray  # [N, 3] watertight object mesh (object frame)
    object_faces: np.ndarray  # [M, 3]
    hand_qadr: np.ndarray = field(default_factory=lambda: np.zeros((15, 3), np.int64))
    hand_act: np.ndarray = field(default_factory=lambda: np.zeros((15, 3), np.int64))
    hand_jnt: np.ndarray = field(default_factory=lambda: np.zeros((15, 3), np.int64))
    base_range: np.ndarray = field(default_factory=lambda: np.zeros((15, 3, 2)))
    object_qadr: int = 0
    object_body: int = 0
    palm_mocap: int = 0
    hand_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    object_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


# -- hand geometry from the skin ---------------------------------------------------------


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def hand_geometry(hand, shape=None, cfg: HandConfig | None = None) -> HandGeometry:
    """Bone frames, capsules and palm skin of ``hand`` at ``shape`` ([S] or None), from its rest pose."""
    import torch

    from gshoi.hand.topology import KEYPOINT_OF_JOINT, MANO_JOINT_NAMES, MANO_PARENTS

    cfg = HandConfig() if cfg is None else cfg
    shape_t = None if shape is None else torch.as_tensor(np.asarray(shape, np.float64)).reshape(1, -1)
    with torch.no_grad():
        out = hand.forward(
            torch.zeros(1, NUM_JOINTS, 3, dtype=torch.float64), None, shape_t, with_vertices=True
        )
    frames = out.frames[0].double().numpy()  # [16, 4, 4]
    kp = out.keypoints[0].double().numpy()  # [21, 3]
    verts = out.vertices[0].double().numpy()  # [V, 3]
    owner = np.asarray(hand.skin_weights).argmax(1)  # [V] dominant bone of each vertex
    rel = np.stack([np.eye(4)] + [_inv(frames[MANO_PARENTS[k]]) @ frames[k] for k in range(1, NUM_JOINTS)])
    capsules: dict[int, Capsule] = {}
    for k in range(1, NUM_JOINTS):
        Tinv = _inv(frames[k])
        local = verts[owner == k] @ Tinv[:3, :3].T + Tinv[:3, 3]  # [n, 3] in bone k's frame
        length = float(np.linalg.norm(kp[KEYPOINT_OF_JOINT[k] + 1] - kp[KEYPOINT_OF_JOINT[k]]))
        if len(local) < 10:
            raise GshoiError(
                f"hand skin has only {len(local)} vertices on {MANO_JOINT_NAMES[k]}: cannot size it"
            )
        x = local[:, 0]
        distal = k in DISTAL_JOINTS
        lo, hi = (0.1, 0.7) if distal else (0.15, 0.85)
        mid = (x > lo * length) & (x < hi * length)  # cross-sections away from the joints and the tip
        centre = np.median(local[mid, 1:], axis=0)  # [2] axis offset (y, z)
        radial = np.linalg.norm(local[mid, 1:] - centre, axis=1)
        r = float(np.percentile(radial, cfg.radius_percentile))
        end = max(float(x.max()) - r, 0.5 * length) if distal else length
        capsules[k] = Capsule(np.array([0.0, *centre]), np.array([end, *centre]), r)
    T0 = _inv(frames[0])
    palm = verts[owner == 0] @ T0[:3, :3].T + T0[:3, 3]
    pieces = palm_pieces(palm, cfg.palm_pieces[0], cfg.palm_pieces[1])
    return HandGeometry(rel, capsules, palm, pieces, np.asarray(hand.limits, np.float64), hand.side)


def palm_pieces(palm: np.ndarray, nx: int, nz: int, overlap: float = 0.002) -> list[np.ndarray]:
    """Split the palm's skin [P, 3] (wrist frame) into ``nx`` × ``nz`` cells along the hand (x) and
    across it (z), cut at vertex quantiles, each grown by ``overlap`` (m) so their hulls leave no
    cracks. The palm is concave (its hollow between the thenar and hypothenar pads), so one
    hull would bridge the hollow and report penetration where the skin has none."""
    xe = np.quantile(palm[:, 0], np.linspace(0, 1, nx + 1))
    ze = np.quantile(palm[:, 2], np.linspace(0, 1, nz + 1))
    pieces = []
    for i in range(nx):
        for j in range(nz):
            sel = (
                (palm[:, 0] >= xe[i] - overlap)
                & (palm[:, 0] <= xe[i + 1] + overlap)
                & (palm[:, 2] >= ze[j] - overlap)
                & (palm[:, 2] <= ze[j + 1] + overlap)
            )
            pts = palm[sel]
            if len(pts) >= 8 and np.linalg.matrix_rank(pts - pts.mean(0), tol=1e-4) == 3:
                pieces.append(pts)
    return pieces


def frame_states(hand, pose, trans, shape=None) -> list[FrameState]:
    """Per-frame scene inputs. pose: [F, 16, 3], trans: [F, 3], shape: [S] → F states.

    Frames are computed one at a time (float64): batched kernels may round differently
    with the batch size, and contact dynamics amplify the last bit, so a frame's result must
    not depend on which other frames are evaluated with it.
    """
    import torch

    from gshoi.geometry import matrix_to_quaternion

    pose_t = torch.as_tensor(np.asarray(pose), dtype=torch.float32).reshape(-1, NUM_JOINTS, 3).double()
    trans_t = torch.as_tensor(np.asarray(trans), dtype=torch.float32).reshape(-1, 3).double()
    shape_t = None if shape is None else torch.as_tensor(np.asarray(shape), dtype=torch.float32).double()
    states = []
    with torch.no_grad():
        for f in range(pose_t.shape[0]):
            out = hand.forward(pose_t[f : f + 1], trans_t[f : f + 1], shape_t, with_vertices=True)
            wrist = out.frames[0, 0]  # [4, 4]
            states.append(
                FrameState(
                    palm_pos=wrist[:3, 3].numpy().copy(),
                    palm_quat=matrix_to_quaternion(wrist[:3, :3]).numpy().copy(),
                    q=hand.pose_to_euler(pose_t[f]).numpy().copy(),  # [15, 3]
                    skin=out.vertices[0].numpy().copy(),
                )
            )
    return states


# -- the MuJoCo model --------------------------------------------------------------------


def _quat(R: np.ndarray) -> np.ndarray:
    mujoco = require("mujoco", "sim")
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q


def _options(spec, cfg: SimConfig) -> None:
    mujoco = require("mujoco", "sim")
    p = cfg.physics
    spec.compiler.degree = False  # radians everywhere
    opt = spec.option
    opt.timestep = p.timestep
    try:
        opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{p.integrator.upper()}")
        opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{p.cone.upper()}")
        opt.solver = getattr(mujoco.mjtSolver, f"mjSOL_{p.solver.upper()}")
    except AttributeError as exc:
        raise GshoiError(f"sim config physics: unknown integrator/cone/solver name ({exc})") from exc
    opt.impratio = p.impratio
    opt.iterations = p.iterations
    opt.ls_iterations = p.ls_iterations
    opt.tolerance = p.tolerance
    opt.noslip_iterations = p.noslip_iterations
    opt.gravity = [0.0, 0.0, -cfg.stability.gravity]
    # A diverging simulation must show as NaN, not be silently reset to the initial state.
    opt.disableflags = int(opt.disableflags) | int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)


def _contact(geom, cfg: SimConfig, contype: int, conaffinity: int) -> None:
    p = cfg.physics
    geom.contype, geom.conaffinity = contype, conaffinity
    geom.condim = p.condim
    geom.friction = list(p.friction)
    geom.solref = list(p.solref)
    geom.solimp = list(p.solimp)


def _add_hand(spec, geo: HandGeometry, cfg: SimConfig) -> None:
    from gshoi.hand.topology import MANO_JOINT_NAMES, MANO_PARENTS

    mujoco = require("mujoco", "sim")
    h = cfg.hand
    palm = spec.worldbody.add_body()
    palm.name = C.HAND_PREFIX + "wrist"
    palm.mocap = True
    for i, pts in enumerate(geo.palm_pieces):
        mesh = spec.add_mesh()
        mesh.name = f"{C.HAND_PREFIX}palm_{i}"
        mesh.uservert = pts.ravel().tolist()
        mesh.maxhullvert = 64
        g = palm.add_geom()
        g.name = mesh.name
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = mesh.name
        g.density = h.density
        g.rgba = [0.88, 0.72, 0.62, 1.0]
        _contact(g, cfg, C.HAND_CONTYPE, C.HAND_CONAFFINITY)
    bodies = {0: palm}
    for k in range(1, NUM_JOINTS):
        name = C.HAND_PREFIX + MANO_JOINT_NAMES[k]
        body = bodies[MANO_PARENTS[k]].add_body()
        body.name = name
        body.pos = geo.rel[k][:3, 3].tolist()
        body.quat = _quat(geo.rel[k][:3, :3]).tolist()
        if h.gravcomp:
            body.gravcomp = 1.0
        kind = joint_kind(k)
        for a, axis in enumerate(AXES):
            j = body.add_joint()
            j.name = f"{name}_{axis}"
            j.type = mujoco.mjtJoint.mjJNT_HINGE
            j.axis = np.eye(3)[a].tolist()
            j.pos = [0.0, 0.0, 0.0]
            j.armature = h.armature
            j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            lo, hi = geo.limits[k - 1, a]
            j.range = [lo - h.limit_margin_rad, hi + h.limit_margin_rad]
            act = spec.add_actuator()
            act.name = j.name
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.target = j.name
            act.set_to_position(kp=h.kp[kind][a], dampratio=h.dampratio)
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            tau = h.torque_limit[kind][a]
            act.forcerange = [-tau, tau]
        cap = geo.capsules[k]
        g = body.add_geom()
        g.name = name
        g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        g.fromto = [*cap.a.tolist(), *cap.b.tolist()]
        g.size = [cap.radius, 0.0, 0.0]
        g.density = h.density
        g.rgba = [0.88, 0.72, 0.62, 1.0]
        _contact(g, cfg, C.HAND_CONTYPE, C.HAND_CONAFFINITY)
        bodies[k] = body


def _add_object(spec, obj: ObjectAsset, cfg: SimConfig) -> None:
    body = spec.worldbody.add_body()
    body.name = C.OBJECT_BODY
    body.add_freejoint().name = C.OBJECT_BODY + "_free"
    body.explicitinertial = True
    body.mass = obj.mass
    body.ipos = obj.com.tolist()
    I = obj.inertia
    body.fullinertia = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    add_object_hulls(spec, body, obj, cfg, massless=True)  # the inertial comes from the watertight mesh


def add_object_hulls(spec, body, obj: ObjectAsset, cfg: SimConfig, *, massless: bool = False) -> None:
    """One mesh geom per convex hull of ``obj`` on ``body``, with the object's contact settings;
    ``massless``: the geoms add no mass (the body's inertial is set explicitly)."""
    mujoco = require("mujoco", "sim")
    for i, (v, f) in enumerate(obj.hulls):
        mesh = spec.add_mesh()
        mesh.name = f"{C.OBJECT_HULL_PREFIX}{i}"
        mesh.uservert = np.asarray(v, np.float64).ravel().tolist()
        mesh.userface = np.asarray(f, np.int64).ravel().tolist()
        mesh.maxhullvert = cfg.object.max_hull_vertices
        g = body.add_geom()
        g.name = mesh.name
        g.type = mujoco.mjtGeom.mjGEOM_MESH
        g.meshname = mesh.name
        if massless:
            g.mass = 0.0
        g.rgba = [0.35, 0.55, 0.85, 1.0]
        _contact(g, cfg, C.OBJECT_CONTYPE, C.OBJECT_CONAFFINITY)


def _add_visuals(spec) -> None:
    """Sky and lights for pictures (no effect on the physics)."""
    mujoco = require("mujoco", "sim")
    sky = spec.add_texture()
    sky.name = "sky"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1, sky.rgb2 = [0.95, 0.96, 1.0], [0.7, 0.75, 0.82]
    sky.width = sky.height = 256
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    for pos, direction in (((0.4, -0.4, 0.8), (-0.4, 0.4, -0.8)), ((-0.5, 0.3, 0.4), (0.5, -0.3, -0.4))):
        light = spec.worldbody.add_light()
        light.pos, light.dir = list(pos), list(direction)
        light.diffuse = [0.35, 0.35, 0.35]
        light.castshadow = False


def build_scene(hand, obj, shape=None, config: SimConfig | None = None) -> Scene:
    """Compile a hand–object model.

    Args:
        hand: a HandModel (OpenHand or ManoHand).
        obj: an :class:`~sim.objects.ObjectAsset`, a mesh path, a built-in shape name or a Trimesh.
        shape: [S] hand shape (default zeros).
        config: simulation settings (default :func:`~sim.config.load_config`).
    """
    from gshoi.hand.topology import MANO_JOINT_NAMES
    from sim.objects import ObjectAsset, load_object

    mujoco = require("mujoco", "sim")
    cfg = load_config() if config is None else config
    if not isinstance(obj, ObjectAsset):
        obj = load_object(obj, cfg.object)
    geo = hand_geometry(hand, shape, cfg.hand)
    spec = mujoco.MjSpec()
    spec.modelname = f"gshoi_{obj.name}"
    _options(spec, cfg)
    _add_hand(spec, geo, cfg)
    _add_object(spec, obj, cfg)
    _add_visuals(spec)
    try:
        model = spec.compile()
    except ValueError as exc:  # MuJoCo reports compile errors as ValueError
        raise GshoiError(f"MuJoCo could not compile the scene for object {obj.name}: {exc}") from exc
    scene = Scene(
        model=model,
        config=cfg,
        object_info=obj.summary(),
        hand_faces=np.asarray(hand.faces, np.int64),
        object_vertices=np.asarray(obj.mesh.vertices, np.float64),
        object_faces=np.asarray(obj.mesh.faces, np.int64),
    )
    for k in range(1, NUM_JOINTS):
        for a, axis in enumerate(AXES):
            name = f"{C.HAND_PREFIX}{MANO_JOINT_NAMES[k]}_{axis}"
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
            scene.hand_jnt[k - 1, a] = jid
            scene.hand_qadr[k - 1, a] = model.jnt_qposadr[jid]
            scene.hand_act[k - 1, a] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            scene.base_range[k - 1, a] = model.jnt_range[jid]
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.OBJECT_BODY)
    scene.object_body = body
    scene.object_qadr = int(model.jnt_qposadr[model.body_jntadr[body]])
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.HAND_PREFIX + "wrist")
    scene.palm_mocap = int(model.body_mocapid[palm])
    scene.object_geoms = np.flatnonzero(model.geom_bodyid == body)
    scene.hand_geoms = np.flatnonzero((model.geom_bodyid != body) & (model.geom_bodyid != 0))
    log.debug("scene %s: %d bodies, %d dofs, %d geoms", spec.modelname, model.nbody, model.nv, model.ngeom)
    return scene


def apply_frame(scene: Scene, data, state: FrameState, *, squeeze: bool = True) -> None:
    """Reset ``data`` to one frame: wrist, joint angles, actuator targets, object at rest at the origin."""
    mujoco = require("mujoco", "sim")
    m = scene.model
    mujoco.mj_resetData(m, data)
    data.mocap_pos[scene.palm_mocap] = state.palm_pos
    data.mocap_quat[scene.palm_mocap] = state.palm_quat
    q = np.asarray(state.q, np.float64)
    target = q.copy()
    if squeeze:
        if scene.config.hand.squeeze == "contact":  # the offsets depend on the frame's contacts
            data.qpos[scene.hand_qadr.ravel()] = q.ravel()
            a = scene.object_qadr
            data.qpos[a : a + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
            mujoco.mj_forward(m, data)
        target += squeeze_offsets(scene, data, q)
    # Joint ranges never exclude the frame's own angles or targets.
    rng = scene.base_range.copy()
    rng[..., 0] = np.minimum(rng[..., 0], np.minimum(q, target) - 1e-3)
    rng[..., 1] = np.maximum(rng[..., 1], np.maximum(q, target) + 1e-3)
    m.jnt_range[scene.hand_jnt.ravel()] = rng.reshape(-1, 2)
    data.qpos[scene.hand_qadr.ravel()] = q.ravel()
    data.ctrl[scene.hand_act.ravel()] = target.ravel()
    a = scene.object_qadr
    data.qpos[a : a + 7] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    mujoco.mj_forward(m, data)
