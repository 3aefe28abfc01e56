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


def tick_steps(frames, rate: float, t0: float, ticks: int) -> list:
    """Stepped-mode ticks (:class:`hardware.teleop.loop.Step`) at ``rate`` from ``t0``, each seeing
    the newest of ``frames`` (HandFrames in time order) whose timestamp has come, and the new ones."""
    from hardware.teleop.loop import Step

    steps, j, newest = [], 0, None
    for n in range(ticks):
        t = t0 + n / rate
        new = []
        while j < len(frames) and frames[j].timestamp <= t + 1e-12:
            newest = frames[j]
            new.append(newest)
            j += 1
        steps.append(Step(t, newest, True, new))
    return steps


def random_euler(hand, n: int, generator, dtype=None):
    """[n, 15, 3] finger Euler angles drawn uniformly within ``hand.limits`` (one ``torch.rand`` call)."""
    import torch

    dtype = torch.get_default_dtype() if dtype is None else dtype
    lim = hand.limits.to(dtype)
    return lim[..., 0] + (lim[..., 1] - lim[..., 0]) * torch.rand(n, 15, 3, generator=generator, dtype=dtype)


def fake_grasps(hand, mesh, n, *, seed, kinds=None, frames=40, fps=30.0, object_id="", accept=None, **_):
    """A fast, seeded stand-in for ``gshoi.data.grasps.synthesize_grasps`` (no contact search): an
    open hand beside the object with smooth finger motion. For tests of the builder's machinery
    (resumption, crash safety), imported by name in subprocesses as ``helpers:fake_grasps``."""
    from types import SimpleNamespace

    import numpy as np
    import torch

    from gshoi.data.track import PoseTrack

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, frames)[:, None, None]
    out = []
    for k in range(n):
        wiggle = (
            0.3 * np.sin(2 * np.pi * (t + rng.uniform(0, 1, (1, 15, 3)))) * rng.uniform(0.2, 1, (1, 15, 3))
        )
        pose = torch.zeros(frames, 16, 3)
        pose[:, 1:] = torch.as_tensor(wiggle, dtype=torch.float32)
        trans = torch.as_tensor(
            np.array([0.1, 0.0, 0.0]) + rng.normal(0, 0.01, (frames, 3)), dtype=torch.float32
        )
        track = PoseTrack.from_pose(hand, pose, trans, object_id=object_id, fps=fps)
        result = accept(track) if accept is not None else {"success": True}
        if result["success"]:
            out.append(SimpleNamespace(track=track, kind=(kinds or ["power"])[0], stats={"fake": k}))
    return out


def load_bench(name: str):
    """The module ``bench/<name>.py`` (bench/ is not a package), imported by file path."""
    import importlib.util
    import sys

    path = REPO_ROOT / "bench" / f"{name}.py"
    mod_name = f"bench_{name}"
    if mod_name in sys.modules:
        return sys.modules[mod_name]
    spec = importlib.util.spec_from_file_location(mod_name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = mod
    spec.loader.exec_module(mod)
    return mod


def tiny_hand_dataset(root, hand):
    """Four balls in train, one 14-frame hand track beside each; tracker noise in the manifest."""
    import torch
    import trimesh

    from gshoi.data.dataset import DatasetWriter
    from gshoi.data.noise import TrackerNoise
    from gshoi.data.track import PoseTrack
    from gshoi.gaussians.synthetic import synthetic_object_gaussians

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    g = synthetic_object_gaussians(mesh, n_surface=600, n_interior=50, seed=0)
    w = DatasetWriter(root, preset="test", noise={"tracker": TrackerNoise().to_dict()})
    F = 14
    for i, oid in enumerate(("ball0", "ball1", "ball2", "ball3")):
        w.add_object(oid, mesh, g, split="train")
        pose = torch.zeros(F, 16, 3)
        pose[:, 1:, 2] = torch.linspace(0.1, 0.4, F)[:, None]  # fingers closing
        trans = torch.tensor([0.07 + 0.005 * i, 0.0, 0.0]).repeat(F, 1)
        w.add_sequence(f"s{i}", oid, PoseTrack.from_pose(hand, pose, trans, object_id=oid))
    w.write_manifest()
