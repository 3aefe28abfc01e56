"""Hand–object representations behind one interface: ``get_representation("j2gs"|"anchor", **cfg)``.

See :mod:`gshoi.reprs.base` for the contract and docs/j2gs.md for the defaults and their
measured trade-offs. :func:`build_cache` precomputes clean training features.
"""

from __future__ import annotations

from gshoi.reprs.anchor_offsets import LENGTH_SCALE, AnchorRepresentation
from gshoi.reprs.anchor_selection import AnchorSelection, select_anchors, trajectory_distance
from gshoi.reprs.base import ReprContext, Representation, window_starts
from gshoi.reprs.j2gs import J2GSRepresentation
from gshoi.reprs.registry import REPRESENTATIONS, get_representation

__all__ = [
    "LENGTH_SCALE",
    "REPRESENTATIONS",
    "AnchorRepresentation",
    "AnchorSelection",
    "J2GSRepresentation",
    "ReprContext",
    "Representation",
    "build_cache",
    "get_representation",
    "select_anchors",
    "trajectory_distance",
    "window_starts",
]


def __getattr__(attr: str):  # the cache pulls in safetensors/tqdm: import it on first use
    if attr in ("build_cache", "cache_path"):
        from gshoi.reprs import cache

        return getattr(cache, attr)
    raise AttributeError(f"module 'gshoi.reprs' has no attribute {attr!r}")
