"""Fixtures of the hardware tests."""

from __future__ import annotations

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
