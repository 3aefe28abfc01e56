"""The representations by name: ``get_representation("j2gs"|"anchor", **cfg)``."""

from __future__ import annotations

from typing import Any

from gshoi.errors import GshoiError
from gshoi.reprs.anchor_offsets import AnchorRepresentation
from gshoi.reprs.base import Representation
from gshoi.reprs.j2gs import J2GSRepresentation

REPRESENTATIONS = {"j2gs": J2GSRepresentation, "anchor": AnchorRepresentation}


def get_representation(name: str, **cfg: Any) -> Representation:
    """The representation ``name`` ("j2gs" or "anchor") with settings ``cfg`` (see each class).

    ``get_representation(**rep.config)`` rebuilds ``rep``.
    """
    if name not in REPRESENTATIONS:
        raise GshoiError(f"unknown representation {name!r}; choose one of {sorted(REPRESENTATIONS)}")
    try:
        return REPRESENTATIONS[name](**cfg)
    except TypeError as exc:
        raise GshoiError(f"bad settings for representation {name!r}: {exc}") from exc
