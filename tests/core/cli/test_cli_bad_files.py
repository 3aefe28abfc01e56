"""The issue's reports at the command line: a broken input file ends in one line naming the file and
the field (exit 2), never a traceback and never advice to unpickle it."""

from __future__ import annotations

import numpy as np
import pytest

from gshoi.cli.main import main
from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import DEMO


@pytest.fixture(scope="module")
def demo() -> dict[str, np.ndarray]:
    with np.load(DEMO / "noisy.npz") as z:
        return {k: z[k] for k in z.files}


def _objects() -> np.ndarray:
    obj = np.empty(3, dtype=object)
    obj[:] = [{"a": 1}, None, "x"]
    return obj


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        ({"finger_pose": np.full((40, 15, 3), "x")}, "finger_pose"),
        ({"shape": np.array(["a"] * 21)}, "shape"),
        ({"format_version": np.arange(2)}, "format_version"),
        ({"keypoints": _objects()}, "keypoints"),  # pickled data: numpy's text said "load it unsafely"
    ],
)
def test_denoise_refuses_a_broken_track_in_one_line(tmp_path, capsys, demo, edit, field):
    track = tmp_path / "RANDOM.npz"
    track.write_bytes(fuzz.npz_bytes({**demo, **edit}))
    args = ["denoise", "--input", str(track), "--object", str(DEMO / "gaussians.ply")]
    assert main([*args, "--output", str(tmp_path / "out.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gshoi: error: ") and "Traceback" not in err and len(err.splitlines()) == 1
    assert "RANDOM.npz" in err and field in err
    for phrase in fuzz.BANNED_PHRASES:
        assert phrase not in err.lower()


@pytest.mark.parametrize("seed", range(3))
def test_denoise_refuses_random_bytes_without_advising_unpickling(tmp_path, capsys, seed):
    track = tmp_path / "RANDOM.npz"
    rng = np.random.default_rng(seed)
    # Random bytes, and random bytes behind numpy's magic: the case numpy answers with pickle advice.
    track.write_bytes(rng.bytes(4096) if seed == 0 else b"\x93NUMPY" + rng.bytes(4096))
    args = ["denoise", "--input", str(track), "--object", str(DEMO / "gaussians.ply")]
    assert main([*args, "--output", str(tmp_path / "out.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gshoi: error: ") and "Traceback" not in err and len(err.splitlines()) == 1
    assert "RANDOM.npz" in err
    for phrase in fuzz.BANNED_PHRASES:
        assert phrase not in err.lower()
