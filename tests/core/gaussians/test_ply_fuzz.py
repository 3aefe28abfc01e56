"""Gaussian PLYs from elsewhere: fuzzed and mutated files are read or refused by name, never crash,
hang or allocate beyond what the file holds; the caps of docs/formats.md ("Limits")."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gshoi.errors import FileFormatError
from gshoi.gaussians import Gaussians, read_ply, write_ply
from gshoi.testing import fuzz
from gshoi.testing.fuzz_targets import ply_target

TRAINER = Path(__file__).resolve().parents[2] / "data" / "gaussians" / "train-64.ply"
NAMES = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1"]
NAMES += ["rot_0", "rot_1", "rot_2", "rot_3"]


def _ply(path: Path, cols: dict[str, np.ndarray], count: int | None = None, dtype: str = "<f4") -> Path:
    n = len(next(iter(cols.values())))
    kind = "double" if dtype.endswith("8") else "float"
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n if count is None else count}"]
    head += [f"property {kind} {k}" for k in cols] + ["end_header"]
    table = np.stack([np.asarray(v, np.float64) for v in cols.values()], 1).astype(dtype)
    path.write_bytes(("\n".join(head) + "\n").encode() + table.tobytes())
    return path


def _cols(n: int = 4) -> dict[str, np.ndarray]:
    c = {k: np.zeros(n) for k in NAMES}
    c["rot_0"] = np.ones(n)
    c["scale_0"], c["scale_1"] = np.full(n, -4.0), np.full(n, -4.0)
    return c


def test_fuzzed_plys_are_read_or_refused_by_name():
    """~150 seeded mutations of the demo's 2DGS file, 3DGS/ASCII/big-endian subsets and a real trainer's."""
    stats = fuzz.assert_clean(ply_target([TRAINER]), 150, seed=0)
    assert stats["inputs"] >= 150


@pytest.mark.parametrize(("name", "value"), [("scale_0", 1000.0), ("scale_1", 100.0), ("scale_0", -1000.0)])
def test_overflowing_log_scales_are_refused_by_name_without_warnings(tmp_path, name, value):
    c = _cols()
    c[name][2] = value
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # np.exp must not overflow on the way to the refusal
        with pytest.raises(FileFormatError, match=rf"s\.ply: vertex property '{name}' = .* at vertex 2"):
            read_ply(_ply(tmp_path / "s.ply", c))


def test_huge_logits_give_open_unit_opacities_without_warnings(tmp_path):
    c = _cols()
    c["opacity"][:] = [1e30, -1e30, 800.0, -800.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = read_ply(_ply(tmp_path / "o.ply", c))
    assert bool(((g.opacities > 0) & (g.opacities < 1)).all())


def test_values_beyond_the_output_dtype_are_refused(tmp_path):
    c = _cols()
    c["x"][1] = 1e300  # finite as double, inf as float32
    path = _ply(tmp_path / "d.ply", c, dtype="<f8")
    with pytest.raises(FileFormatError, match=r"d\.ply: vertex property 'x' = 1e\+300 at vertex 1"):
        read_ply(path)
    assert read_ply(path, dtype=torch.float64).means[1, 0] == 1e300


@pytest.mark.parametrize("count", [10**12, 5])
def test_a_vertex_count_the_file_cannot_hold_is_refused_before_reading(tmp_path, monkeypatch, count):
    path = _ply(tmp_path / "c.ply", _cols(4), count=count)
    monkeypatch.setattr(Path, "read_bytes", lambda self: pytest.fail("read the whole file"))
    with pytest.raises(FileFormatError, match=rf"c\.ply: .*element 'vertex' declares {count}"):
        read_ply(path)


def test_the_gaussian_cap_keyword_and_environment_variable(tmp_path, monkeypatch):
    path = _ply(tmp_path / "cap.ply", _cols(10))
    with pytest.raises(
        FileFormatError, match=r"cap\.ply: element 'vertex' declares 10 Gaussians.*max_gaussians"
    ):
        read_ply(path, max_gaussians=9)
    monkeypatch.setenv("GSHOI_MAX_GAUSSIANS", "9")
    with pytest.raises(FileFormatError, match="GSHOI_MAX_GAUSSIANS"):
        read_ply(path)
    assert read_ply(path, max_gaussians=10).num == 10  # the keyword wins over the variable
    monkeypatch.setenv("GSHOI_MAX_GAUSSIANS", "lots")
    with pytest.raises(Exception, match="GSHOI_MAX_GAUSSIANS='lots' is not a number"):
        read_ply(path)


def test_a_vertex_element_without_properties_is_refused(tmp_path):
    (tmp_path / "e.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nend_header\n" + bytes(40)
    )
    with pytest.raises(FileFormatError, match=r"e\.ply: element 'vertex' has no properties"):
        read_ply(tmp_path / "e.ply")


def test_the_real_trainer_file_in_the_test_data_reads():
    g = read_ply(TRAINER)
    assert g.num == 64 and g.sh_degree == 3
    g.validate()


_finite = st.floats(-50, 50, allow_nan=False, width=32)


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(
    n=st.integers(1, 6),
    deg=st.integers(0, 2),
    values=st.lists(_finite, min_size=6 * 16 * 3 + 6 * 12, max_size=6 * 16 * 3 + 6 * 12),
)
def test_valid_gaussians_round_trip(tmp_path_factory, n, deg, values):
    v = np.array(values, dtype=np.float64)
    K = (deg + 1) ** 2
    q = torch.tensor(v[: 4 * n].reshape(n, 4)) + torch.tensor([3.0, 0, 0, 0], dtype=torch.float64)
    g = Gaussians(
        torch.tensor(v[4 * n : 7 * n].reshape(n, 3)),
        q / q.norm(dim=-1, keepdim=True),
        torch.exp(torch.tensor(v[7 * n : 9 * n].reshape(n, 2)) / 10),
        torch.sigmoid(torch.tensor(v[9 * n : 10 * n])).clamp(1e-6, 1 - 1e-6),
        torch.tensor(v[12 * n : 12 * n + n * K * 3].reshape(n, K, 3)),
    )
    path = write_ply(g, tmp_path_factory.mktemp("rt") / "g.ply", precision="double")
    back = read_ply(path, dtype=torch.float64)
    for a, b in (
        (g.means, back.means),
        (g.scales, back.scales),
        (g.sh, back.sh),
        (g.opacities, back.opacities),
    ):
        assert torch.allclose(a, b, rtol=1e-12, atol=1e-12)


_HEADER_LINES = [
    "element vertex 3", "property float x", "property uchar y", "format ascii 1.0",
    "format binary_little_endian 1.0", "element face 2", "comment c",
    "property list uchar int vertex_indices", "element vertex 99999999999",
]  # fmt: skip


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(header=st.lists(st.sampled_from(_HEADER_LINES), max_size=8), body=st.binary(max_size=64))
def test_arbitrary_headers_are_refused_by_name(tmp_path_factory, header, body):
    data = ("\n".join(["ply", *header, "end_header"]) + "\n").encode() + body
    sample = fuzz.Sample({"h.ply": data}, "h.ply", "hypothesis header")
    o = fuzz.run_one(ply_target(), sample, tmp_path_factory.mktemp("h"))
    assert o.kind == "refused", o
