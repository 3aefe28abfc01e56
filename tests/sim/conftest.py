"""Fixtures of the MuJoCo tests: the optional modules, skipping the test when one is missing.

``sim`` imports MuJoCo and CoACD only where it needs them, so its configs, hand geometry and
voxel intersection volumes are tested without them.
"""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session")
def mujoco():
    """The ``mujoco`` module (the ``sim`` extra): scenes, stepping, contacts."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # read once, at import: offscreen, no display
    return pytest.importorskip("mujoco")


@pytest.fixture(scope="session")
def coacd():
    """The ``coacd`` module (the ``sim`` extra): convex decomposition of non-convex objects."""
    return pytest.importorskip("coacd")
