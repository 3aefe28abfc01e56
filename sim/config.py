"""Simulation settings: dataclass defaults mirrored by ``configs/sim.yaml`` (which explains them).

:func:`load_config` starts from the defaults here and applies a YAML file on top, so an
installed package without the repository's ``configs/`` still works; a key the dataclasses
do not know is an error that names the file and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gshoi.config import read_yaml, update_dataclass

#: Per joint kind: (twist x, abduction y, flexion z).
Triple = tuple[float, float, float]


@dataclass
class PhysicsConfig:
    timestep: float = 0.002
    integrator: str = "implicitfast"
    cone: str = "elliptic"
    impratio: float = 10.0
    solver: str = "newton"
    iterations: int = 100
    ls_iterations: int = 50
    tolerance: float = 1e-8
    noslip_iterations: int = 0
    solref: tuple[float, float] = (0.005, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    friction: Triple = (0.8, 0.005, 0.0001)
    condim: int = 4


@dataclass
class CoacdConfig:
    threshold: float = 0.05
    resolution: int = 1000
    preprocess_resolution: int = 40
    mcts_nodes: int = 20
    mcts_iterations: int = 100
    mcts_max_depth: int = 3
    max_convex_hull: int = 24
    max_ch_vertex: int = 128
    seed: int = 0


@dataclass
class ObjectConfig:
    density: float = 500.0
    convex_tolerance: float = 0.005
    max_hull_vertices: int = 128
    cache_dir: str | None = None
    coacd: CoacdConfig = field(default_factory=CoacdConfig)


@dataclass
class HandConfig:
    radius_percentile: float = 60.0
    palm_pieces: tuple[int, int] = (6, 4)
    density: float = 1000.0
    armature: float = 2e-4
    dampratio: float = 1.0
    squeeze: str = "contact"
    squeeze_rad: float = 0.15
    squeeze_force_n: float = 3.0
    squeeze_reach_mm: float = 3.0
    squeeze_max_rad: float = 0.4
    gravcomp: bool = True
    limit_margin_rad: float = 0.1
    kp: dict[str, Triple] = field(
        default_factory=lambda: {
            "mcp": (0.5, 1.0, 2.0),
            "pip": (0.3, 0.3, 1.0),
            "dip": (0.2, 0.2, 0.5),
            "thumb_cmc": (1.0, 2.0, 3.0),
            "thumb_mcp": (0.5, 0.5, 1.5),
            "thumb_ip": (0.2, 0.2, 0.6),
        }
    )
    torque_limit: dict[str, Triple] = field(
        default_factory=lambda: {
            "mcp": (0.3, 0.5, 1.5),
            "pip": (0.2, 0.2, 0.8),
            "dip": (0.1, 0.1, 0.4),
            "thumb_cmc": (0.5, 1.5, 2.0),
            "thumb_mcp": (0.3, 0.3, 1.0),
            "thumb_ip": (0.1, 0.1, 0.5),
        }
    )


@dataclass
class StabilityConfig:
    criterion: str = "settle"
    settle_s: float = 0.5
    max_settle_disp_mm: float = 20.0
    contact_grace_s: float = 0.05
    duration_s: float = 1.0
    gravity: float = 9.81
    success_disp_mm: float = 20.0
    contact_dist_mm: float = 2.0


@dataclass
class PenetrationConfig:
    voxel_pitch_mm: float = 2.0


@dataclass
class SimConfig:
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    object: ObjectConfig = field(default_factory=ObjectConfig)
    hand: HandConfig = field(default_factory=HandConfig)
    stability: StabilityConfig = field(default_factory=StabilityConfig)
    penetration: PenetrationConfig = field(default_factory=PenetrationConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def digest(self, section: str) -> str:
        """Short hash of one section (cache keys depend only on what affects them)."""
        text = json.dumps(dataclasses.asdict(getattr(self, section)), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> SimConfig:
    """Defaults, then ``path`` (default: the repository's ``configs/sim.yaml`` if present), then
    ``overrides``.

    ``overrides`` is a nested mapping like the YAML file (e.g. ``{"stability": {"duration_s": 0.5}}``).
    """
    from sim.constants import DEFAULT_CONFIG

    cfg = SimConfig()
    if path is None and DEFAULT_CONFIG.exists():
        path = DEFAULT_CONFIG
    if path is not None:
        update_dataclass(cfg, read_yaml(path, "simulation config"), str(path))
    if overrides:
        update_dataclass(cfg, overrides, "overrides")
    return cfg
