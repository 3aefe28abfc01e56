"""Plain helpers shared by test modules (fixtures live in the conftest.py files).

``tests/`` is on ``sys.path`` (see tests/conftest.py), so a test module imports this as
``helpers``; it imports nothing heavy at module level.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

#: The repository root: pyproject.toml, configs/, the gshoi, sim and hardware packages.
REPO_ROOT = Path(__file__).resolve().parents[1]


def wait_until(pred: Callable[[], object], timeout: float = 5.0) -> bool:
    """Poll ``pred`` every 10 ms until it is true or ``timeout`` seconds have passed; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def random_euler(hand, n: int, generator, dtype=None):
    """[n, 15, 3] finger Euler angles drawn uniformly within ``hand.limits`` (one ``torch.rand`` call)."""
    import torch

    dtype = torch.get_default_dtype() if dtype is None else dtype
    lim = hand.limits.to(dtype)
    return lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(n, 15, 3, generator=generator, dtype=dtype)
