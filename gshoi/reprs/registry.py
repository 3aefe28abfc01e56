"""The representations by name: ``get_representation("j2gs"|"anchor", **cfg)``."""

from __future__ import annotations

import inspect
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
    if not isinstance(name, str) or name not in REPRESENTATIONS:
        raise GshoiError(f"unknown representation name {name!r:.60}; choose one of {sorted(REPRESENTATIONS)}")
    cls = REPRESENTATIONS[name]
    # A setting must have its default's type (settings come from checkpoints' config.json).
    for k, p in inspect.signature(cls).parameters.items():
        if k not in cfg or p.default is inspect.Parameter.empty or p.default is None:
            continue
        v, d = cfg[k], p.default
        numeric = isinstance(d, int | float) and not isinstance(d, bool)
        ok = (isinstance(v, int | float) and not isinstance(v, bool)) if numeric else isinstance(v, type(d))
        if not ok:
            raise GshoiError(
                f"bad settings for representation {name!r}: {k} = {v!r:.60} must be a "
                f"{'number' if numeric else type(d).__name__}"
            )
    try:
        return cls(**cfg)
    except TypeError as exc:
        raise GshoiError(f"bad settings for representation {name!r}: {exc}") from exc
