"""Rebuild the shipped skin asset: ``python -m gshoi.hand.build_asset``.

The asset holds the canonical right-hand skin (vertices, faces, skinning weights, parts,
shape weights) and its fitted joint regressor, so that importing gshoi never meshes
anything. Run this after changing :mod:`gshoi.hand.anatomy` or :mod:`gshoi.hand.skin`
and commit the result; ``tests/core/hand/test_hand_mesh.py`` checks that the two agree.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

ASSET_PATH = Path(__file__).parent / "assets" / "openhand_right.npz"


def build_asset_arrays() -> dict[str, np.ndarray]:
    """The asset's arrays, freshly built (deterministic)."""
    from gshoi.hand.openhand import OpenHand, skin_to_arrays
    from gshoi.hand.regress import build_joint_regressor
    from gshoi.hand.skin import build_skin

    arrays = skin_to_arrays(build_skin())
    hand = OpenHand.from_arrays(arrays)
    E = build_joint_regressor(
        arrays["vertices"],
        arrays["parts"],
        method="fitted",
        hand=hand,
        skin_weights=arrays["skin_weights"],
    )
    arrays["regressor"] = E.astype(np.float32)
    return arrays


def main() -> None:
    logging.basicConfig(level=logging.INFO)
    arrays = build_asset_arrays()
    from gshoi.io import atomic_path

    with atomic_path(ASSET_PATH) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    logging.info(
        "wrote %s (%d vertices, %.0f kB)",
        ASSET_PATH,
        len(arrays["vertices"]),
        ASSET_PATH.stat().st_size / 1e3,
    )


if __name__ == "__main__":
    main()
