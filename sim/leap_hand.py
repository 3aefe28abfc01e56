"""A MuJoCo model of the LEAP hand built from its kinematic YAML, with an object in the scene.

``gshoi teleop --servo sim`` drives this model (docs/teleop.md, "The simulated hand"). The
robot description is the one the retargeter uses (``hardware/robots/leap_hand.yaml``): the CLI
parses it with :func:`hardware.robots.chain.load_robot_spec` and passes the parsed spec in
(``sim`` never imports ``hardware``; any object with the same fields works). From it:

* the **palm** is a body fixed at the world origin, so the world frame *is* the YAML's palm
  frame (+x to the fingertips, +y the palm normal, +z to the thumb; metres); a box stands in
  for its geometry;
* each **chain** is a serial tree of bodies, one per joint, each with one hinge about the
  joint's axis through the joint's point. Every body frame is parallel to the palm frame at
  q = 0, so body offsets are the YAML's joint offsets and MuJoCo's forward kinematics is the
  same product of exponentials as the chain model's (a test checks the fingertips against
  :class:`hardware.robots.chain.ChainHand` at random angles);
* links are capsules from joint to joint (the last to the fingertip), a site marks each
  fingertip (``<chain>_tip``);
* every joint has a **position actuator** with the YAML's limits as joint range and control
  range, a torque limit, damping ratio 1 and reflected-motor armature: a stand-in for a
  current-capped DYNAMIXEL in position mode. Finger bodies are gravity-compensated;
* the **object** (an :class:`sim.objects.ObjectAsset`, i.e. its convex pieces) is a static
  body at the given pose in the palm frame. Hand geoms touch the object, never each other.

:class:`LeapHandSim` is the plant the hardware layer's servo adapter drives (set targets, step
to a time, read joint state, switch actuation off for "torque off"); it also reports the
per-finger contact force and depth with the object (force feedback) and snapshots for video.
Names come from :mod:`sim.constants`; ids are looked up by name once, at build time.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gshoi.errors import GshoiError, require
from sim import constants as C
from sim.config import SimConfig, load_config

log = logging.getLogger(__name__)

__all__ = ["LeapHandSim", "LeapSimConfig", "build_leap_model"]


@dataclass
class LeapSimConfig:
    """Actuation and geometry of the simulated LEAP hand (SI units: N·m, rad, kg·m², m).

    Attributes:
        kp: position gain of every actuator (N·m/rad).
        dampratio: damping ratio of the position actuators (1 = critically damped).
        torque_limit: actuator torque limit (N·m); an XC330-M288 at the LEAP API's 350 mA cap
            gives about 0.4 N·m.
        armature: reflected rotor inertia per joint (kg·m²); keeps the light links stable at a
            2 ms step and sets the bandwidth (sqrt(kp / armature) ≈ 30 rad/s).
        link_radius: capsule radius of the finger links.
        palm_half_size: half sizes of the palm box (x, y, z), centred at ``palm_center``.
        palm_center: palm box centre in the palm frame.
        max_lag_s: an advance asked to simulate more than this at once simulates only this
            much (a stalled caller never turns into a long blocking burst of steps).
    """

    kp: float = 2.0
    dampratio: float = 1.0
    torque_limit: float = 0.4
    armature: float = 0.002
    link_radius: float = 0.010
    palm_half_size: tuple[float, float, float] = (0.05, 0.012, 0.062)
    palm_center: tuple[float, float, float] = (0.045, 0.0, 0.0)
    max_lag_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("kp", "dampratio", "torque_limit", "armature", "link_radius", "max_lag_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v) and v > 0):
                raise GshoiError(f"LEAP sim config: {name} must be a positive number, got {v!r}")
        for name in ("palm_half_size", "palm_center"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise GshoiError(
                    f"LEAP sim config: {name} must be 3 finite numbers, got {getattr(self, name)!r}"
                )
        if min(self.palm_half_size) <= 0:
            raise GshoiError(f"LEAP sim config: palm_half_size must be positive, got {self.palm_half_size}")


@dataclass
class LeapModel:
    """A compiled LEAP-hand scene and the ids the plant needs (looked up by name once)."""

    model: object  # mujoco.MjModel
    joint_names: tuple[str, ...]  # in the order of the arrays below
    chain_names: tuple[str, ...]
    qadr: np.ndarray  # [N] qpos address per joint
    dofadr: np.ndarray  # [N] qvel address per joint
    act: np.ndarray  # [N] actuator id per joint
    lower: np.ndarray  # [N] joint range (rad)
    upper: np.ndarray
    tip_sites: np.ndarray  # [C] site id per chain
    chain_geoms: list[np.ndarray]  # per chain: its link geom ids
    object_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    camera: int = -1
    xml: str = ""


def _quat(R: np.ndarray) -> list[float]:
    mujoco = require("mujoco", "sim")
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return q.tolist()


def _look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> list[float]:
    """Quaternion of a MuJoCo camera at ``eye`` looking at ``target`` with ``up`` up in the image
    (a camera looks along its −z, image right = +x, image up = +y)."""
    f = target - eye
    f = f / np.linalg.norm(f)
    right = np.cross(f, up)
    right = right / np.linalg.norm(right)
    return _quat(np.stack([right, np.cross(right, f), -f], axis=1))


def build_leap_model(
    robot,
    obj=None,
    object_pose: np.ndarray | None = None,
    *,
    config: LeapSimConfig | None = None,
    sim_config: SimConfig | None = None,
) -> LeapModel:
    """Compile the LEAP-hand scene.

    Args:
        robot: a parsed robot-hand spec (``hardware.robots.chain.RobotSpec`` or anything with
            ``name`` and ``chains``, each with ``name``, ``joints`` [``name``, ``offset``,
            ``axis``, ``limits``] and ``tip``; metres, palm frame).
        obj: an :class:`sim.objects.ObjectAsset`, an object spec (``shape:NAME``, ``FAMILY-NNNN``,
            a mesh file) or None for the hand alone.
        object_pose: [4, 4] the object's pose in the palm frame (default identity).
        config: actuation and geometry (default :class:`LeapSimConfig`).
        sim_config: physics settings (timestep, solver, contact; default ``configs/sim.yaml``).
    """
    mujoco = require("mujoco", "sim")
    from sim.scene import _add_visuals, _contact, _options

    cfg = LeapSimConfig() if config is None else config
    scfg = load_config() if sim_config is None else sim_config
    spec = mujoco.MjSpec()
    spec.modelname = f"leap_{getattr(robot, 'name', 'hand')}"
    _options(spec, scfg)
    palm = spec.worldbody.add_body()
    palm.name = C.LEAP_PALM_BODY
    g = palm.add_geom()
    g.name = C.LEAP_LINK_PREFIX + "palm"
    g.type = mujoco.mjtGeom.mjGEOM_BOX
    g.size = list(map(float, cfg.palm_half_size))
    g.pos = list(map(float, cfg.palm_center))
    g.rgba = [0.2, 0.2, 0.22, 1.0]
    _contact(g, scfg, C.HAND_CONTYPE, C.HAND_CONAFFINITY)
    joint_names: list[str] = []
    for chain in robot.chains:
        parent, prev = palm, np.zeros(3)
        points = np.cumsum([np.asarray(j.offset, np.float64) for j in chain.joints], axis=0)
        ends = [*points[1:], points[-1] + np.asarray(chain.tip, np.float64)]
        for k, (j, p, end) in enumerate(zip(chain.joints, points, ends, strict=True)):
            body = parent.add_body()
            body.name = C.LEAP_LINK_PREFIX + j.name
            body.pos = (p - prev).tolist()  # frames stay parallel to the palm frame at q = 0
            body.gravcomp = 1.0
            hinge = body.add_joint()
            hinge.name = j.name
            hinge.type = mujoco.mjtJoint.mjJNT_HINGE
            hinge.axis = np.asarray(j.axis, np.float64).tolist()
            hinge.pos = [0.0, 0.0, 0.0]
            hinge.armature = cfg.armature
            hinge.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            hinge.range = [float(j.limits[0]), float(j.limits[1])]
            act = spec.add_actuator()
            act.name = C.LEAP_ACTUATOR_PREFIX + j.name
            act.trntype = mujoco.mjtTrn.mjTRN_JOINT
            act.target = j.name
            act.set_to_position(kp=cfg.kp, dampratio=cfg.dampratio)
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.ctrlrange = [float(j.limits[0]), float(j.limits[1])]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-cfg.torque_limit, cfg.torque_limit]
            seg = end - p
            n = float(np.linalg.norm(seg))
            geom = body.add_geom()
            geom.name = C.LEAP_LINK_PREFIX + j.name
            geom.density = 1200.0  # printed PLA links with a servo: about 1.2 g/cm³
            geom.rgba = [0.92, 0.92, 0.9, 1.0] if k == len(chain.joints) - 1 else [0.25, 0.25, 0.28, 1.0]
            if n > 2 * cfg.link_radius:
                geom.type = mujoco.mjtGeom.mjGEOM_CAPSULE
                # The distal capsule's far cap ends at the fingertip point (the pad centre).
                stop = seg * (1.0 - cfg.link_radius / n) if k == len(chain.joints) - 1 else seg
                geom.fromto = [0.0, 0.0, 0.0, *stop.tolist()]
                geom.size = [cfg.link_radius, 0.0, 0.0]
            else:  # a short link (the LEAP's MCP-abduction block): a sphere at its middle
                geom.type = mujoco.mjtGeom.mjGEOM_SPHERE
                geom.pos = (0.5 * seg).tolist()
                geom.size = [cfg.link_radius, 0.0, 0.0]
            _contact(geom, scfg, C.HAND_CONTYPE, C.HAND_CONAFFINITY)
            if k == len(chain.joints) - 1:
                site = body.add_site()
                site.name = chain.name + C.LEAP_TIP_SITE_SUFFIX
                site.pos = seg.tolist()
                site.size = [0.003, 0.0, 0.0]
            joint_names.append(j.name)
            parent, prev = body, p
    if obj is not None:
        _add_static_object(spec, obj, object_pose, scfg)
    cam = spec.worldbody.add_camera()
    cam.name = C.LEAP_CAMERA
    eye, target = np.array([0.02, 0.30, 0.16]), np.array([0.11, 0.02, 0.0])
    cam.pos = eye.tolist()
    cam.quat = _look_at(eye, target, np.array([1.0, 0.0, 0.0]))
    cam.fovy = 45.0
    _add_visuals(spec)
    try:
        model = spec.compile()
    except ValueError as exc:  # MuJoCo reports compile errors as ValueError
        raise GshoiError(f"MuJoCo could not compile the LEAP hand scene: {exc}") from exc
    return _index(model, robot, joint_names, spec.to_xml())


def _add_static_object(spec, obj, pose: np.ndarray | None, scfg: SimConfig) -> None:
    from sim.objects import ObjectAsset, load_object
    from sim.scene import add_object_hulls

    if not isinstance(obj, ObjectAsset):
        obj = load_object(obj, scfg.object)
    T = np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise GshoiError(f"object pose must be a finite [4, 4] matrix, got shape {T.shape}")
    body = spec.worldbody.add_body()
    body.name = C.OBJECT_BODY
    body.pos = T[:3, 3].tolist()
    body.quat = _quat(T[:3, :3])
    add_object_hulls(spec, body, obj, scfg)


def _index(model, robot, joint_names: list[str], xml: str) -> LeapModel:
    mujoco = require("mujoco", "sim")

    def ident(kind, name: str) -> int:
        i = mujoco.mj_name2id(model, kind, name)
        if i < 0:
            raise GshoiError(f"LEAP hand scene: no {kind.name} named {name!r}")
        return int(i)

    J = mujoco.mjtObj.mjOBJ_JOINT
    jid = np.array([ident(J, n) for n in joint_names])
    chains = tuple(c.name for c in robot.chains)
    geoms = []
    for c in robot.chains:
        bodies = [ident(mujoco.mjtObj.mjOBJ_BODY, C.LEAP_LINK_PREFIX + j.name) for j in c.joints]
        geoms.append(np.flatnonzero(np.isin(model.geom_bodyid, bodies)))
    obj_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, C.OBJECT_BODY)
    return LeapModel(
        model=model,
        joint_names=tuple(joint_names),
        chain_names=chains,
        qadr=model.jnt_qposadr[jid].copy(),
        dofadr=model.jnt_dofadr[jid].copy(),
        act=np.array([ident(mujoco.mjtObj.mjOBJ_ACTUATOR, C.LEAP_ACTUATOR_PREFIX + n) for n in joint_names]),
        lower=model.jnt_range[jid, 0].copy(),
        upper=model.jnt_range[jid, 1].copy(),
        tip_sites=np.array([ident(mujoco.mjtObj.mjOBJ_SITE, c + C.LEAP_TIP_SITE_SUFFIX) for c in chains]),
        chain_geoms=geoms,
        object_geoms=np.flatnonzero(model.geom_bodyid == obj_body)
        if obj_body >= 0
        else np.zeros(0, np.int64),
        camera=ident(mujoco.mjtObj.mjOBJ_CAMERA, C.LEAP_CAMERA),
        xml=xml,
    )


class LeapHandSim:
    """The simulated LEAP hand as a plant: targets in, joint state out, stepped on demand.

    The hardware layer's ``PlantServoHand`` drives it (limits, step caps and torque off are
    the servo interface's; this class only simulates). Joint arrays use ``joint_order`` (the
    servo config's joint names; default the model's), mapped to MuJoCo ids by name once.
    Not thread-safe: one thread steps it; :meth:`snapshot` copies what a renderer needs.
    Torque off is the model's actuation flag, so build one plant per compiled model.
    """

    def __init__(
        self, lm: LeapModel, joint_order: Sequence[str] | None = None, config: LeapSimConfig | None = None
    ):
        mujoco = require("mujoco", "sim")
        self._mj = mujoco
        self.lm = lm
        self.model = lm.model
        self.data = mujoco.MjData(lm.model)
        self.config = LeapSimConfig() if config is None else config
        order = tuple(lm.joint_names if joint_order is None else joint_order)
        missing = [n for n in order if n not in lm.joint_names]
        if missing:
            raise GshoiError(
                f"the LEAP hand model has no joints {missing}; its joints are {list(lm.joint_names)}"
            )
        idx = np.array([lm.joint_names.index(n) for n in order])
        self.joint_names = order
        self._qadr, self._dofadr, self._act = lm.qadr[idx], lm.dofadr[idx], lm.act[idx]
        self.lower, self.upper = lm.lower[idx].copy(), lm.upper[idx].copy()
        self.timestep = float(lm.model.opt.timestep)
        self._owner = np.full(lm.model.ngeom, -1, np.int64)  # geom → chain index (-1: not a finger)
        for c, geoms in enumerate(lm.chain_geoms):
            self._owner[geoms] = c
        self._is_object = np.zeros(lm.model.ngeom, bool)
        self._is_object[lm.object_geoms] = True
        self.torque = False
        self.steps = 0
        self.lag_s = 0.0  # simulated time skipped because an advance asked for more than max_lag_s
        self.set_torque(False)

    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, q: np.ndarray) -> None:
        """Joints at ``q`` (clipped into the ranges), at rest, targets = ``q``, time 0."""
        q = np.clip(np.asarray(q, np.float64), self.lower, self.upper)
        self._mj.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = q
        self.data.ctrl[self._act] = q
        self._mj.mj_forward(self.model, self.data)

    def set_target(self, q: np.ndarray) -> None:
        """Position targets [N] rad (the actuators' control range clips them again)."""
        self.data.ctrl[self._act] = np.asarray(q, np.float64)

    def set_torque(self, on: bool) -> None:
        """Actuation on or off for every joint (off: the fingers go limp, like torque off)."""
        flag = int(self._mj.mjtDisableBit.mjDSBL_ACTUATION)
        opt = self.model.opt
        opt.disableflags = (int(opt.disableflags) & ~flag) if on else (int(opt.disableflags) | flag)
        self.torque = bool(on)

    def advance(self, dt: float) -> int:
        """Simulate ``dt`` seconds (whole steps; at most ``max_lag_s``). Returns the steps taken."""
        if not dt > 0:
            return 0
        if dt > self.config.max_lag_s:
            self.lag_s += dt - self.config.max_lag_s
            dt = self.config.max_lag_s
        n = int(dt / self.timestep + 1e-9)
        for _ in range(n):
            self._mj.mj_step(self.model, self.data)
        self.steps += n
        return n

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position [N] rad, velocity [N] rad/s, actuator torque [N] N·m)."""
        d = self.data
        return d.qpos[self._qadr].copy(), d.qvel[self._dofadr].copy(), d.actuator_force[self._act].copy()

    def finite(self) -> bool:
        """Whether the simulation state is finite (a diverged step shows as NaN, never a reset)."""
        d = self.data
        return bool(np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())

    def fingertips(self) -> np.ndarray:
        """[C, 3] fingertip sites in the palm frame (m), chain order of the robot file."""
        return self.data.site_xpos[self.lm.tip_sites].copy()

    def contact_depths(self) -> np.ndarray:
        """[C] per chain: the deepest penetration (m, ≥ 0) of its links into the object; 0 apart."""
        out = np.zeros(len(self.lm.chain_names))
        d = self.data
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            if self._is_object[g1]:
                g1, g2 = g2, g1
            c = self._owner[g1]
            if c >= 0 and self._is_object[g2] and con.dist < 0:
                out[c] = max(out[c], -float(con.dist))
        return out

    def contact_forces(self) -> np.ndarray:
        """[C] per chain: the summed normal force (N, ≥ 0) of its contacts with the object; 0 apart.

        MuJoCo's contacts are stiff (penetration stays in the tens of micrometres), so force, not
        :meth:`contact_depths`, is the signal that says how hard a finger presses."""
        out = np.zeros(len(self.lm.chain_names))
        d, f6 = self.data, np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            if self._is_object[g1]:
                g1, g2 = g2, g1
            c = self._owner[g1]
            if c >= 0 and self._is_object[g2]:
                self._mj.mj_contactForce(self.model, d, i, f6)
                out[c] += max(float(f6[0]), 0.0)
        return out

    def snapshot(self) -> np.ndarray:
        """A copy of qpos (all a renderer needs: the object is static)."""
        return self.data.qpos.copy()
