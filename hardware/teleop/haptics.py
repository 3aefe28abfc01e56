"""Force feedback to a LucidGloves glove from the contact per finger (``--force-feedback``).

Per finger (glove order :data:`GLOVE_FINGERS`: thumb, index, middle, ring, pinky) the contact
becomes a force command 0 (free) … 1000 (fully restrained). Two sources:

* ``--servo sim``: the MuJoCo hand's contacts with the object (:func:`sim_forces`): per robot
  chain the summed normal contact force, ``1000 · clip(F / full_force_n, 0, 1)``. (MuJoCo's
  contacts are stiff, so their depth stays in the tens of micrometres: force is the signal.)
  The LEAP hand has no pinky, whose command stays 0;
* any other servo: the tracked human hand against the object's signed distance
  (:class:`FingertipSdfDepth`; :class:`gshoi.mesh.MeshSDF` sampled on a grid, :class:`GridSdf`,
  since an exact query costs ~20 ms): a fingertip keypoint lies on the
  finger's axis, ``pad_radius_m`` inside the skin, so depth = ``pad_radius_m − sdf`` and the
  command is ``1000 · clip(depth / full_depth_m, 0, 1)`` (:func:`depth_to_force`).

Threads: the control thread only hands the newest input to :meth:`ForceFeedback.publish` (a
copy and an event); a worker thread computes commands (the SDF query takes ~1 ms), rate-limits
the commands (at most ``rate_hz`` writes, each finger's value moving by at most ``max_step``
per write, a write only when something changed or every ``keepalive_s``) and writes through the
glove reader's own force-feedback writer (``LucidGlovesTracker.send_force_feedback``, the real
``A…B…C…D…E…`` protocol). An input older than ``stale_s`` counts as no contact (the fingers are
released when tracking stops), a failing write is counted, never raised, and closing sends all
zeros at once so a glove is never left locked.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gshoi.errors import GshoiError

log = logging.getLogger(__name__)

GLOVE_FINGERS = ("thumb", "index", "middle", "ring", "pinky")
#: Fingertip keypoints (MediaPipe order) in glove order.
FINGERTIP_KEYPOINTS = (4, 8, 12, 16, 20)
FORCE_MAX = 1000.0


class ForceFeedbackConfigError(GshoiError, ValueError):
    """A force-feedback setting is out of range (a ValueError too, so the YAML loader names the file)."""


@dataclass
class ForceFeedbackConfig:
    """Settings of :class:`ForceFeedback` (metres, seconds, force units 0…1000).

    Attributes:
        full_depth_m: human source: contact depth that gives the full force (1000).
        full_force_n: sim source: contact force that gives the full force (1000).
        pad_radius_m: human source: fingertip keypoint to skin distance (force starts at
            ``sdf < pad_radius_m``).
        rate_hz: force-feedback writes per second at most.
        max_step: largest change of one finger's value per write (rate limit).
        keepalive_s: resend an unchanged command this often.
        stale_s: an input older than this counts as no contact.
    """

    full_depth_m: float = 0.01
    full_force_n: float = 2.0
    pad_radius_m: float = 0.008
    rate_hz: float = 50.0
    max_step: float = 250.0
    keepalive_s: float = 0.5
    stale_s: float = 0.25

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("full_depth_m", 1e-5, 1.0),
            ("full_force_n", 1e-4, 1e4),
            ("pad_radius_m", 0.0, 0.1),
            ("rate_hz", 1.0, 1000.0),
            ("max_step", 1.0, FORCE_MAX),
            ("keepalive_s", 0.01, 3600.0),
            ("stale_s", 0.001, 3600.0),
        ):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or not math.isfinite(v)
                or not lo <= v <= hi
            ):
                raise ForceFeedbackConfigError(
                    f"force feedback: {name} must be a number in [{lo:g}, {hi:g}], got {v!r}"
                )
            setattr(self, name, float(v))


def depth_to_force(depth: np.ndarray, full_depth_m: float) -> np.ndarray:
    """Contact depths [5] (m; NaN: unknown) → force commands [5] in 0…1000 (NaN and ≤ 0 → 0)."""
    d = np.asarray(depth, dtype=np.float64)
    d = np.where(np.isfinite(d), d, 0.0)
    return FORCE_MAX * np.clip(d / full_depth_m, 0.0, 1.0)


def sim_forces(chain_forces: np.ndarray | None, chain_names, full_force_n: float) -> np.ndarray:
    """Robot chain contact forces (N, chain order of the robot file) → force commands [5] in glove
    order, 0…1000; a finger the robot lacks (the LEAP's pinky) is 0."""
    out = np.zeros(len(GLOVE_FINGERS))
    if chain_forces is None:
        return out
    for name, f in zip(chain_names, np.asarray(chain_forces, dtype=np.float64), strict=True):
        if name in GLOVE_FINGERS and np.isfinite(f):
            out[GLOVE_FINGERS.index(name)] = FORCE_MAX * min(max(f / full_force_n, 0.0), 1.0)
    return out


class GridSdf:
    """:class:`gshoi.mesh.MeshSDF` sampled once on a regular grid, then trilinear lookups.

    An exact query builds libigl's tree every call (~20 ms for 5 points on a 5k-face mesh), too
    slow for 50 Hz on a shared machine; sampled at ``cell`` (3 mm) over the object's bounding box
    grown by ``margin`` (2 cm), a lookup takes microseconds and is off by ~h²/(8R) (0.03 mm on
    the 38 mm sphere). Outside the grid the distance is +inf (far: no force), so ``margin`` must
    exceed the force's onset distance (``pad_radius_m``).
    """

    def __init__(self, sdf, lo, hi, cell: float = 0.003, max_points: int = 200_000) -> None:
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        n = np.maximum(np.ceil((hi - lo) / cell).astype(int) + 1, 2)
        while int(np.prod(n)) > max_points:  # a big object: coarser cells
            cell *= 1.25
            n = np.maximum(np.ceil((hi - lo) / cell).astype(int) + 1, 2)
        self.lo, self.cell, self.shape = lo, float(cell), tuple(int(x) for x in n)
        axes = [lo[i] + cell * np.arange(n[i]) for i in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        self.values = np.asarray(sdf.distance(pts), dtype=np.float64).reshape(self.shape)

    @classmethod
    def of(cls, mesh, margin: float = 0.02, cell: float = 0.003) -> GridSdf:
        """From a mesh (anything with ``vertices``, ``faces`` and ``bounds``)."""
        from gshoi.mesh import MeshSDF

        b = np.asarray(mesh.bounds, dtype=np.float64)
        return cls(MeshSDF.of(mesh), b[0] - margin, b[1] + margin, cell)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """points [..., 3] (object frame) → signed distance [P] (m; +inf outside the grid)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        u = (p - self.lo) / self.cell
        n = np.array(self.shape)
        inside = np.all((u >= 0) & (u <= n - 1), axis=1) & np.isfinite(u).all(axis=1)
        out = np.full(len(p), np.inf)
        if not inside.any():
            return out
        u = u[inside]
        i0 = np.minimum(np.floor(u).astype(int), n - 2)
        f = u - i0
        v = self.values
        acc = np.zeros(len(u))
        for dx in (0, 1):
            wx = f[:, 0] if dx else 1 - f[:, 0]
            for dy in (0, 1):
                wy = f[:, 1] if dy else 1 - f[:, 1]
                for dz in (0, 1):
                    wz = f[:, 2] if dz else 1 - f[:, 2]
                    acc += wx * wy * wz * v[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
        out[inside] = acc
        return out


class FingertipSdfDepth:
    """Human hand keypoints (tracker frame) → per-finger depth into the object (glove order, m);
    :meth:`forces` maps them to commands.

    Args:
        sdf: the object's signed distance (object frame, metres): a :class:`GridSdf` (fast) or a
            :class:`gshoi.mesh.MeshSDF` (exact); anything with ``distance(points)``.
        object_pose: [4, 4] the object's pose in the tracker frame (None: identity).
        pad_radius_m: fingertip keypoint to skin distance.
    """

    def __init__(self, sdf, object_pose: np.ndarray | None = None, pad_radius_m: float = 0.008) -> None:
        self.sdf = sdf
        T = np.eye(4) if object_pose is None else np.asarray(object_pose, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise GshoiError(f"object pose must be a finite [4, 4] matrix, got shape {T.shape}")
        self._R_inv, self._t = T[:3, :3].T, T[:3, 3]
        self.pad_radius_m = float(pad_radius_m)

    def __call__(self, keypoints: np.ndarray) -> np.ndarray:
        kp = np.asarray(keypoints, dtype=np.float64)
        if kp.shape != (21, 3) or not np.isfinite(kp).all():
            return np.zeros(len(GLOVE_FINGERS))
        tips = (kp[list(FINGERTIP_KEYPOINTS)] - self._t) @ self._R_inv.T  # object frame
        return np.maximum(self.pad_radius_m - self.sdf.distance(tips), 0.0)

    def forces(self, full_depth_m: float) -> Callable[[np.ndarray], np.ndarray]:
        """keypoints → force commands [5] (0…1000), for :class:`ForceFeedback`."""
        return lambda kp: depth_to_force(self(kp), full_depth_m)


class ForceFeedback:
    """The force-feedback worker (module docstring).

    Args:
        send: writes five values 0…1000 (``LucidGlovesTracker.send_force_feedback``).
        force_fn: the published input → force commands [5] (glove order, 0…1000); None: the input
            is the commands.
        config: rates and mapping.
        clock: seconds (monotonic).
    """

    def __init__(
        self,
        send: Callable[[np.ndarray], object],
        force_fn: Callable[[np.ndarray], np.ndarray] | None = None,
        config: ForceFeedbackConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._send = send
        self._force_fn = force_fn
        self.cfg = ForceFeedbackConfig() if config is None else config
        self._clock = clock
        self._lock = threading.Lock()
        self._input: np.ndarray | None = None
        self._input_t = -math.inf
        self._wake = threading.Event()
        self._stop = threading.Event()
        self.sent = np.zeros(len(GLOVE_FINGERS))  # the command in effect on the glove
        self._last_send_t = -math.inf
        self.counts = {"published": 0, "writes": 0, "write_errors": 0, "input_errors": 0}
        self.max_force = 0.0
        self._thread: threading.Thread | None = None

    # -- control thread ----------------------------------------------------------------------
    def publish(self, value: np.ndarray) -> None:
        """The newest input (keypoints or force commands); never blocks, never raises."""
        try:
            v = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            return
        with self._lock:
            self._input, self._input_t = v, self._clock()
        self.counts["published"] += 1
        self._wake.set()

    # -- worker ------------------------------------------------------------------------------
    def start(self) -> ForceFeedback:
        self._thread = threading.Thread(target=self._run, name="teleop-force-feedback", daemon=True)
        self._thread.start()
        return self

    def target(self) -> np.ndarray:
        """Force commands [5] the newest input asks for (0 when stale or unusable)."""
        with self._lock:
            value, t = self._input, self._input_t
        if value is None or self._clock() - t > self.cfg.stale_s:
            return np.zeros(len(GLOVE_FINGERS))
        try:
            force = value if self._force_fn is None else self._force_fn(value)
            force = np.asarray(force, dtype=np.float64).reshape(len(GLOVE_FINGERS))
        except Exception as exc:  # bad input never stops the worker
            self.counts["input_errors"] += 1
            if self.counts["input_errors"] == 1:
                log.warning("force feedback: cannot compute the contact forces (%s); sending 0", exc)
            return np.zeros(len(GLOVE_FINGERS))
        return np.clip(np.where(np.isfinite(force), force, 0.0), 0.0, FORCE_MAX)

    def step(self) -> bool:
        """One rate-limited update; returns whether a command was written."""
        now = self._clock()
        if now - self._last_send_t < 1.0 / self.cfg.rate_hz - 1e-9:
            return False
        goal = self.target()
        step = self.cfg.max_step
        new = np.rint(self.sent + np.clip(goal - self.sent, -step, step))
        if np.array_equal(new, self.sent) and now - self._last_send_t < self.cfg.keepalive_s:
            return False
        return self._write(new, now)

    def _write(self, values: np.ndarray, now: float) -> bool:
        try:
            self._send(values)
        except Exception as exc:  # an unplugged glove: counted, retried on the next update
            self.counts["write_errors"] += 1
            if self.counts["write_errors"] == 1:
                log.warning("force feedback: write failed (%s); retrying", exc)
            return False
        self.sent = values.copy()
        self._last_send_t = now
        self.counts["writes"] += 1
        self.max_force = max(self.max_force, float(values.max()))
        return True

    def _run(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        while not self._stop.is_set():
            self._wake.wait(period)
            self._wake.clear()
            if self._stop.is_set():
                break
            self.step()
            left = self._last_send_t + period - self._clock()
            if left > 0:
                self._stop.wait(left)

    def close(self) -> dict:
        """Stop the worker and release every finger (all zeros, at once)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._write(np.zeros(len(GLOVE_FINGERS)), self._clock())
        return self.stats()

    def stats(self) -> dict:
        return {**self.counts, "max_force": self.max_force, "last": self.sent.tolist()}
