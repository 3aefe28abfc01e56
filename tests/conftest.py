"""Fixtures shared by the whole suite.

Layout: ``tests/core/<area>/`` tests the core package ``gshoi`` (one folder per subpackage,
root modules in ``tests/core/``), ``tests/sim/`` and ``tests/hardware/`` the other two
packages, and the top-level test files the project as a whole (lock, architecture, versions).
There are no ``__init__.py`` files: pytest's default ``prepend`` import mode puts each test
file's folder, and this file's folder ``tests/``, on ``sys.path``, so test file names must be
unique and the helper modules here (``helpers``, ``synthetic_mano``) import by name. A test
module never imports another test module.

Quick run: ``pytest -m "not slow"`` skips the long tests (marked ``@pytest.mark.slow``).
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def hand():
    """The built-in right hand, ``OpenHand()``; shared read-only (tests never mutate it).

    Test modules about another hand model (the MANO tests) override it with their own ``hand``.
    """
    from gshoi.hand import OpenHand

    return OpenHand()


@pytest.fixture(scope="module")
def one_torch_thread():
    """Torch on one thread for a module's tests, restored afterwards: tiny models and small batched
    FK run fastest so on a loaded 2-core machine. Use with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")`` so that it is set up before the
    module's other module-scoped fixtures."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
