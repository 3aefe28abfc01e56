"""Resource caps of gshoi's loaders: inputs that would need unreasonable memory are refused up front.

Each cap has a default, an environment variable and (where a loader takes one) a keyword
argument; the keyword wins, then the variable, then the default. They are documented in
docs/formats.md ("Limits"):

=========================  =======================  ===========  ==========================================
cap                        variable                 default      refuses
=========================  =======================  ===========  ==========================================
``max_gaussians``          ``GSHOI_MAX_GAUSSIANS``  10,000,000   a PLY with more vertices (``read_ply``)
``max_track_frames``       ``GSHOI_MAX_TRACK_FRAMES`` 1,000,000  a pose track / sequence with more frames
``npz_max_ratio``          ``GSHOI_NPZ_MAX_RATIO``  10           .npz members inflating to more than this
                                                                 times the archive's size (a zip bomb) …
``npz_min_bytes``          ``GSHOI_NPZ_MIN_BYTES``  16 MiB       … unless they stay below this many bytes
=========================  =======================  ===========  ==========================================
"""

from __future__ import annotations

import os

from gshoi.errors import GshoiError

__all__ = ["CAPS", "cap"]

#: name → (environment variable, default).
CAPS: dict[str, tuple[str, float]] = {
    "max_gaussians": ("GSHOI_MAX_GAUSSIANS", 10_000_000),
    "max_track_frames": ("GSHOI_MAX_TRACK_FRAMES", 1_000_000),
    "npz_max_ratio": ("GSHOI_NPZ_MAX_RATIO", 10),
    "npz_min_bytes": ("GSHOI_NPZ_MIN_BYTES", 16 << 20),
}


def cap(name: str, override: float | None = None) -> float:
    """The value of cap ``name``: ``override`` if given, else its environment variable, else the default.

    A variable that is not a positive number raises :class:`GshoiError` naming it.
    """
    var, default = CAPS[name]
    if override is not None:
        value, source = override, f"{name}={override!r}"
    else:
        raw = os.environ.get(var)
        if raw is None or not raw.strip():
            return default
        source = f"environment variable {var}={raw!r}"
        try:
            value = float(raw.replace("_", ""))
        except ValueError:
            raise GshoiError(f"{source} is not a number") from None
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise GshoiError(f"{source} must be a positive number")
    return int(value) if float(value).is_integer() else float(value)
