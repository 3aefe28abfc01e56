"""Geometry-aware de-penetration (GDP, paper Algorithms 1–3): re-bend penetrating fingers.

GDP moves finger flexion only; the push translates the whole hand where the palm is inside.

- :mod:`gshoi.gdp.walk`: the entry point :func:`depenetrate` and the paper's per-finger δz walk;
- :mod:`gshoi.gdp.batched`: the batched variant that finds the same angles with a few large renders;
- :mod:`gshoi.gdp.cameras`: PeneDepth (bone cameras) and the per-finger kinematic chain;
- :mod:`gshoi.gdp.problem`: settings, result, and the per-call problem both methods share;
- :mod:`gshoi.gdp.push`: the hand push after GDP (beyond the paper; ``push_out``);
- :mod:`gshoi.gdp.close`: contact closing after GDP (beyond the paper; ``close_contacts``);
- :mod:`gshoi.gdp.skin`: posing hand-Gaussian centres for those two steps.
"""

from gshoi.gdp.problem import CAPS, METHODS, GDPConfig, GDPResult
from gshoi.gdp.walk import depenetrate

__all__ = ["CAPS", "METHODS", "GDPConfig", "GDPResult", "depenetrate"]
