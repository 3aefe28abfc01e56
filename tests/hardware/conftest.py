"""Fixtures of the hardware tests."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session")
def dxl():
    """The ``dynamixel_sdk`` module; skips the test when it is not installed (the ``hardware`` extra).

    Only tests that talk to a bus need it: the DYNAMIXEL emulator, the servo configs, the command
    filter and the simulated servo hand are plain Python.
    """
    return pytest.importorskip("dynamixel_sdk")


@pytest.fixture(scope="session")
def websockets():
    """The ``websockets`` module (the ``hardware`` extra): the Leap WebSocket tracker and its emulator."""
    return pytest.importorskip("websockets")


@pytest.fixture(scope="session")
def pyserial():
    """pyserial's ``serial`` module (the ``hardware`` extra): the LucidGloves reader opens the
    emulated glove's pseudo-terminal with it (the glove emulator itself is plain Python)."""
    return pytest.importorskip("serial")


@pytest.fixture(scope="session")
def mujoco():
    """The ``mujoco`` module (the ``sim`` extra): ``--servo sim``, the MuJoCo LEAP hand."""
    os.environ.setdefault("MUJOCO_GL", "egl")  # read once, at import: offscreen, no display
    return pytest.importorskip("mujoco")
