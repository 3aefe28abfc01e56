"""Names, bitmasks and paths shared by the simulation modules."""

from __future__ import annotations

import os
from pathlib import Path

#: Contact bitmasks. MuJoCo makes a contact when ``(contype1 & conaffinity2) or
#: (contype2 & conaffinity1)``: hand geoms (2, 1) never touch each other, object
#: geoms (1, 2) touch the hand but not each other.
HAND_CONTYPE, HAND_CONAFFINITY = 2, 1
OBJECT_CONTYPE, OBJECT_CONAFFINITY = 1, 2

#: The six gravity directions of the six-direction test, in the object frame.
SIX_DIRECTIONS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("+x", (1.0, 0.0, 0.0)),
    ("-x", (-1.0, 0.0, 0.0)),
    ("+y", (0.0, 1.0, 0.0)),
    ("-y", (0.0, -1.0, 0.0)),
    ("+z", (0.0, 0.0, 1.0)),
    ("-z", (0.0, 0.0, -1.0)),
)

#: Body / geom name prefixes in the compiled model.
HAND_PREFIX = "hand_"
OBJECT_BODY = "object"
OBJECT_HULL_PREFIX = "object_hull_"

#: Report fields, per frame and aggregated.
METRIC_KEYS = ("sim_disp_mm", "success_6dir", "pen_max_mm", "pen_mean_mm", "iv_cm3")

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO_ROOT / "configs" / "sim.yaml"


def default_cache_dir() -> Path:
    """Where convex decompositions of built-in or read-only meshes are cached.

    ``$GSHOI_CACHE`` if set, else ``$XDG_CACHE_HOME/gshoi`` (``~/.cache/gshoi``).
    """
    if os.environ.get("GSHOI_CACHE"):
        return Path(os.environ["GSHOI_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "gshoi"


#: The LEAP hand scene (sim/leap_hand.py). Joints keep the robot YAML's names; each joint's
#: position actuator, fingertip site and link geoms are named from it with these affixes.
LEAP_PALM_BODY = "leap_palm"
LEAP_ACTUATOR_PREFIX = "act_"
LEAP_LINK_PREFIX = "leap_link_"
LEAP_TIP_SITE_SUFFIX = "_tip"
LEAP_CAMERA = "teleop_view"
