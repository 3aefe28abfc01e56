"""Small file helpers shared by gshoi's formats (no pickle anywhere)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gshoi.errors import FileFormatError, MissingFileError


def load_npz(path: str | Path, what: str) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, read with ``allow_pickle=False``.

    ``what`` names the format in errors ("pose track", "pose PCA", ...): a missing file is a
    :class:`MissingFileError`, anything unreadable a :class:`FileFormatError`.
    """
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"{what} {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError: all "not a valid npz"
        raise FileFormatError(f"{path}: not a readable {what} .npz ({exc})") from exc


def read_json(path: str | Path):
    """The JSON document in ``path``; unreadable or malformed files raise :class:`FileFormatError`."""
    import json

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: not valid JSON ({exc})") from exc


def json_safe(x):
    """A JSON-safe copy of reports: NaN/inf become None, numpy scalars become Python numbers."""
    import math

    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer | np.bool_):
        return x.item()
    return x
