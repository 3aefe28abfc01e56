"""Gaussian PLY reading and writing: real 3DGS output, hand-made layouts, errors, round trips."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gshoi import geometry as geo
from gshoi.errors import FileFormatError, GshoiError, MissingFileError
from gshoi.gaussians import Gaussians, read_ply, write_ply

REAL = Path("/work/shared/data/gaussians/train-1000.ply")
_NP = {"float": "f4", "double": "f8", "uchar": "u1", "int": "i4", "short": "i2"}


def write_raw_ply(
    path: Path,
    columns: dict[str, np.ndarray],
    *,
    fmt: str = "binary_little_endian",
    types: dict[str, str] | None = None,
    before: list[tuple[str, int]] = (),
    after: list[tuple[str, int]] = (),
) -> Path:
    """A minimal independent PLY writer: one scalar property per column, in the given order.

    ``before`` / ``after`` add elements (name, count) with one float property ``w``.
    """
    types = types or {}
    n = len(next(iter(columns.values())))
    lines = ["ply", f"format {fmt} 1.0", "comment test file"]
    for name, cnt in before:
        lines += [f"element {name} {cnt}", "property float w"]
    lines.append(f"element vertex {n}")
    lines += [f"property {types.get(k, 'float')} {k}" for k in columns]
    for name, cnt in after:
        lines += [f"element {name} {cnt}", "property float w"]
    lines.append("end_header")
    head = ("\n".join(lines) + "\n").encode("ascii")
    if fmt == "ascii":

        def row(i):
            return " ".join(repr(float(columns[k][i])) for k in columns)

        extra = ["0.5"] * sum(c for _, c in before)
        body = "\n".join(extra + [row(i) for i in range(n)] + ["0.5"] * sum(c for _, c in after)) + "\n"
        path.write_bytes(head + body.encode("ascii"))
        return path
    order = "<" if fmt == "binary_little_endian" else ">"
    table = np.empty(n, dtype=[(k, order + _NP[types.get(k, "float")]) for k in columns])
    for k, v in columns.items():
        table[k] = v
    pre = np.full(sum(c for _, c in before), 0.5, dtype=order + "f4").tobytes()
    post = np.full(sum(c for _, c in after), 0.5, dtype=order + "f4").tobytes()
    path.write_bytes(head + pre + table.tobytes() + post)
    return path


def gs3d_columns(n: int, deg: int, seed: int = 0, normals: bool = True) -> dict[str, np.ndarray]:
    """Known stored values of a 3DGS file (three log scales, logit opacity, unnormalised quats)."""
    rng = np.random.default_rng(seed)
    cols: dict[str, np.ndarray] = {}
    for i, k in enumerate("xyz"):
        cols[k] = rng.normal(size=n).astype(np.float32) + i
    if normals:
        for k in ("nx", "ny", "nz"):
            cols[k] = np.zeros(n, np.float32)
    K = (deg + 1) ** 2
    for c in range(3):
        cols[f"f_dc_{c}"] = rng.normal(size=n).astype(np.float32)
    for i in range(3 * (K - 1)):
        cols[f"f_rest_{i}"] = (0.1 * rng.normal(size=n)).astype(np.float32)
    cols["opacity"] = rng.normal(scale=2.0, size=n).astype(np.float32)
    ls = rng.uniform(-7, -3, size=(n, 3)).astype(np.float32)
    ls[np.arange(n), np.arange(n) % 3] = -9.0  # the smallest axis cycles through 0, 1, 2
    for i in range(3):
        cols[f"scale_{i}"] = ls[:, i]
    q = rng.normal(size=(n, 4)) * rng.uniform(0.3, 3.0, size=(n, 1))  # unnormalised
    for i in range(4):
        cols[f"rot_{i}"] = q[:, i].astype(np.float32)
    return cols


def _stored_3d(cols: dict[str, np.ndarray], xyzw: bool = False):
    q = np.stack([cols[f"rot_{i}"] for i in range(4)], 1).astype(np.float64)
    if xyzw:
        q = q[:, [3, 0, 1, 2]]
    R = geo.quaternion_to_matrix(torch.as_tensor(q)).numpy()
    ls = np.stack([cols[f"scale_{i}"] for i in range(3)], 1).astype(np.float64)
    return R, ls


def _check_3d_conversion(g: Gaussians, R: np.ndarray, ls: np.ndarray):
    """The surfel keeps the two largest axes, and its normal is the dropped smallest one."""
    n = len(ls)
    k = np.argmin(ls, 1)
    s = np.exp(ls)
    keep = np.sort(s, 1)[:, 1:]
    got = g.scales.double().numpy()
    assert np.allclose(np.sort(got, 1), keep, rtol=1e-6)
    assert (got.min(1) >= s[np.arange(n), k] - 1e-12).all()  # the dropped axis is the smallest
    Rg = g.rotations.double().numpy()
    normal_stored = R[np.arange(n), :, k]
    assert np.allclose(np.abs((Rg[..., 2] * normal_stored).sum(1)), 1.0, atol=1e-5)
    # Same covariance as the 3D Gaussian with its smallest axis flattened to zero.
    s3 = s.copy()
    s3[np.arange(n), k] = 0.0
    cov3 = np.einsum("nij,nj,nkj->nik", R, s3**2, R)
    s2 = np.concatenate([got, np.zeros((n, 1))], 1)
    cov2 = np.einsum("nij,nj,nkj->nik", Rg, s2**2, Rg)
    assert np.allclose(cov2, cov3, atol=1e-6 * (s**2).max())
    assert np.allclose(np.linalg.det(Rg), 1.0, atol=1e-5)


# -- the real trainer output ----------------------------------------------------------
@pytest.mark.skipif(not REAL.exists(), reason="shared test data not present")
def test_real_3dgs_trainer_file():
    g = read_ply(REAL)
    assert g.num == 1000 and g.sh_degree == 3 and g.sh.shape == (1000, 16, 3)
    g.validate()
    for t in (g.means, g.quats, g.scales, g.opacities, g.sh):
        assert bool(torch.isfinite(t).all())
    assert torch.allclose(g.quats.norm(dim=-1), torch.ones(1000), atol=1e-6)
    # Independent parse by position: the README documents the reference trainer's order.
    raw = REAL.read_bytes()
    start = raw.index(b"end_header\n") + len(b"end_header\n")
    names = [ln.split()[-1] for ln in raw[:start].decode().splitlines() if ln.startswith("property")]
    assert len(names) == 62
    data = np.frombuffer(raw, dtype="<f4", count=1000 * 62, offset=start).reshape(1000, 62)
    cols = {n: data[:, i] for i, n in enumerate(names)}
    assert np.array_equal(g.means.numpy(), data[:, :3])
    assert np.array_equal(g.sh[:, 0].numpy(), data[:, 6:9])
    rest = data[:, 9:54]  # all R, then G, then B: 15 coefficients each
    for c in range(3):
        assert np.array_equal(g.sh[:, 1:, c].numpy(), rest[:, 15 * c : 15 * (c + 1)])
    assert np.allclose(g.opacities.double().numpy(), 1 / (1 + np.exp(-cols["opacity"].astype(np.float64))))
    R, ls = _stored_3d(cols)
    _check_3d_conversion(g, R, ls)


# -- files written here -----------------------------------------------------------------
def test_3dgs_layout_with_sh3_written_by_the_test(tmp_path):
    cols = gs3d_columns(60, deg=3, seed=1)
    g = read_ply(write_raw_ply(tmp_path / "3dgs.ply", cols))
    assert g.num == 60 and g.sh_degree == 3
    assert np.array_equal(g.means.numpy(), np.stack([cols[k] for k in "xyz"], 1))
    assert np.array_equal(g.sh[:, 0].numpy(), np.stack([cols[f"f_dc_{c}"] for c in range(3)], 1))
    for c in range(3):
        for k in range(1, 16):
            assert np.array_equal(g.sh[:, k, c].numpy(), cols[f"f_rest_{15 * c + k - 1}"])
    expect_o = 1 / (1 + np.exp(-cols["opacity"].astype(np.float64)))
    assert np.allclose(g.opacities.double().numpy(), expect_o, rtol=1e-6)
    assert torch.allclose(g.quats.norm(dim=-1), torch.ones(60), atol=1e-6)
    R, ls = _stored_3d(cols)
    _check_3d_conversion(g, R, ls)


def test_gsplat_layout_without_normals(tmp_path):
    cols = gs3d_columns(25, deg=1, seed=2, normals=False)
    g = read_ply(write_raw_ply(tmp_path / "gsplat.ply", cols))
    assert g.num == 25 and g.sh_degree == 1
    R, ls = _stored_3d(cols)
    _check_3d_conversion(g, R, ls)


def test_2dgs_layout_keeps_the_stored_frame(tmp_path):
    cols = gs3d_columns(30, deg=0, seed=3)
    del cols["scale_2"]
    g = read_ply(write_raw_ply(tmp_path / "2dgs.ply", cols))
    q = np.stack([cols[f"rot_{i}"] for i in range(4)], 1).astype(np.float64)
    assert np.allclose(g.quats.double().numpy(), q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-7)
    assert np.allclose(g.scales.double().numpy(), np.exp(np.stack([cols["scale_0"], cols["scale_1"]], 1)))


def test_shuffled_property_order_ascii_and_big_endian(tmp_path):
    cols = gs3d_columns(20, deg=2, seed=4)
    ref = read_ply(write_raw_ply(tmp_path / "ref.ply", cols))
    rng = np.random.default_rng(0)
    names = list(cols)
    shuffled = {k: cols[k] for k in rng.permutation(names)}
    shuffled["red"] = np.arange(20) % 255  # an unrelated extra property
    types = {"red": "uchar"}
    for fmt in ("ascii", "binary_big_endian", "binary_little_endian"):
        g = read_ply(write_raw_ply(tmp_path / f"{fmt}.ply", shuffled, fmt=fmt, types=types))
        for f in ("means", "quats", "scales", "opacities", "sh"):
            assert torch.allclose(getattr(g, f), getattr(ref, f), rtol=1e-6, atol=1e-7), (fmt, f)


def test_other_elements_before_and_after_vertex(tmp_path):
    cols = gs3d_columns(10, deg=0, seed=5)
    ref = read_ply(write_raw_ply(tmp_path / "ref.ply", cols))
    for fmt in ("binary_little_endian", "ascii"):
        p = write_raw_ply(
            tmp_path / f"el_{fmt}.ply", cols, fmt=fmt, before=[("meta", 3)], after=[("face", 2)]
        )
        g = read_ply(p)
        assert torch.allclose(g.means, ref.means) and torch.allclose(g.sh, ref.sh)


def test_xyzw_quaternion_order(tmp_path):
    cols = gs3d_columns(15, deg=0, seed=6)
    p = write_raw_ply(tmp_path / "xyzw.ply", cols)
    g = read_ply(p, quat_order="xyzw")
    R, ls = _stored_3d(cols, xyzw=True)
    _check_3d_conversion(g, R, ls)
    with pytest.raises(FileFormatError, match="quat_order"):
        read_ply(p, quat_order="zyxw")


# -- round trips ----------------------------------------------------------------------------
def _random_gaussians(n: int, deg: int, seed: int) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, 4, generator=g)
    return Gaussians(
        torch.randn(n, 3, generator=g),
        q / q.norm(dim=-1, keepdim=True),
        torch.rand(n, 2, generator=g) * 0.05 + 1e-5,
        torch.rand(n, generator=g).clamp(1e-6, 1 - 1e-6),
        torch.randn(n, (deg + 1) ** 2, 3, generator=g),
    )


@pytest.mark.parametrize("deg", [0, 1, 3])
def test_round_trip(tmp_path, deg):
    g = _random_gaussians(500, deg, seed=deg)
    h = read_ply(write_ply(g, tmp_path / "g.ply"))
    for f in ("means", "quats", "sh"):  # stored as is: bit-exact
        assert torch.equal(getattr(h, f), getattr(g, f)), f
    # logit/log are stored in float32: a few ulps at most.
    assert torch.allclose(h.scales, g.scales, rtol=1e-6, atol=0)
    assert torch.allclose(h.opacities, g.opacities, rtol=1e-6, atol=0)
    d = read_ply(write_ply(g, tmp_path / "d.ply", precision="double"))
    for f in ("means", "quats", "scales", "opacities", "sh"):
        assert torch.equal(getattr(d, f), getattr(g, f)), f


def test_written_file_is_the_2dgs_layout(tmp_path):
    g = _random_gaussians(7, 1, seed=9)
    p = write_ply(g, tmp_path / "g.ply")
    head = p.read_bytes().split(b"end_header\n")[0].decode()
    props = [ln.split()[-1] for ln in head.splitlines() if ln.startswith("property")]
    expect = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    expect += [f"f_rest_{i}" for i in range(9)] + ["opacity", "scale_0", "scale_1"]
    expect += ["rot_0", "rot_1", "rot_2", "rot_3"]
    assert props == expect
    assert "format binary_little_endian 1.0" in head
    assert all(ln.split()[1] == "float" for ln in head.splitlines() if ln.startswith("property"))
    raw = np.frombuffer(p.read_bytes()[len(head) + len("end_header\n") :], dtype="<f4").reshape(7, -1)
    assert np.allclose(
        raw[:, props.index("opacity")], torch.log(g.opacities / (1 - g.opacities)).numpy(), atol=1e-5
    )
    assert np.allclose(raw[:, props.index("scale_1")], torch.log(g.scales[:, 1]).numpy(), atol=1e-5)
    assert np.allclose(raw[:, 3:6], g.normals.numpy(), atol=1e-6)


def test_write_refuses_bad_input(tmp_path):
    g = _random_gaussians(4, 0, seed=0)
    bad = g.clone()
    bad.opacities[0] = 1.0
    with pytest.raises(GshoiError, match="opacities"):
        write_ply(bad, tmp_path / "bad.ply")
    batched = Gaussians(*(t.unsqueeze(0) for t in (g.means, g.quats, g.scales, g.opacities, g.sh)))
    with pytest.raises(FileFormatError, match="batched"):
        write_ply(batched, tmp_path / "b.ply")
    with pytest.raises(FileFormatError, match="0 Gaussians"):
        write_ply(g.subset(slice(0, 0)), tmp_path / "e.ply")


# -- malformed files -----------------------------------------------------------------------
def _valid(tmp_path, **kw) -> dict[str, np.ndarray]:
    return gs3d_columns(5, deg=0, seed=7, **kw)


def test_missing_property(tmp_path):
    cols = _valid(tmp_path)
    del cols["opacity"]
    p = write_raw_ply(tmp_path / "noop.ply", cols)
    with pytest.raises(FileFormatError, match=r"noop\.ply.*missing vertex property 'opacity'"):
        read_ply(p)


def test_wrong_property_type(tmp_path):
    cols = _valid(tmp_path)
    cols["scale_0"] = np.arange(5)
    p = write_raw_ply(tmp_path / "int.ply", cols, types={"scale_0": "int"})
    with pytest.raises(FileFormatError, match=r"int\.ply.*'scale_0' has type int32"):
        read_ply(p)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_values(tmp_path, value):
    cols = _valid(tmp_path)
    cols["rot_2"][3] = value
    p = write_raw_ply(tmp_path / "nan.ply", cols)
    with pytest.raises(FileFormatError, match=r"nan\.ply.*'rot_2'.*NaN/Inf.*vertex 3"):
        read_ply(p)


def test_empty_and_truncated_files(tmp_path):
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    with pytest.raises(FileFormatError, match=r"empty\.ply.*empty"):
        read_ply(empty)
    p = write_raw_ply(tmp_path / "full.ply", _valid(tmp_path))
    raw = p.read_bytes()
    cut = tmp_path / "cut.ply"
    cut.write_bytes(raw[:-10])
    with pytest.raises(FileFormatError, match=r"cut\.ply.*truncated"):
        read_ply(cut)
    head = tmp_path / "head.ply"
    head.write_bytes(raw[: raw.index(b"end_header") + 4])
    with pytest.raises(FileFormatError, match="end_header"):
        read_ply(head)
    zero = tmp_path / "zero.ply"
    zero.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\nend_header\n"
    )
    with pytest.raises(FileFormatError, match="0 Gaussians"):
        read_ply(zero)
    a = write_raw_ply(tmp_path / "a.ply", _valid(tmp_path), fmt="ascii")
    lines = a.read_text().splitlines()
    (tmp_path / "acut.ply").write_text("\n".join(lines[:-2]) + "\n")
    with pytest.raises(FileFormatError, match="truncated"):
        read_ply(tmp_path / "acut.ply")
    bad = lines[:-1] + [lines[-1] + " 7.0"]
    (tmp_path / "abad.ply").write_text("\n".join(bad) + "\n")
    with pytest.raises(FileFormatError, match="expected"):
        read_ply(tmp_path / "abad.ply")


def test_structural_errors(tmp_path):
    with pytest.raises(MissingFileError, match="does not exist"):
        read_ply(tmp_path / "nope.ply")
    (tmp_path / "x.ply").write_bytes(b"solid mesh\n")
    with pytest.raises(FileFormatError, match="not a PLY"):
        read_ply(tmp_path / "x.ply")
    (tmp_path / "nv.ply").write_bytes(
        b"ply\nformat ascii 1.0\nelement face 1\nproperty float w\nend_header\n1\n"
    )
    with pytest.raises(FileFormatError, match="no 'vertex' element"):
        read_ply(tmp_path / "nv.ply")
    (tmp_path / "fmt.ply").write_bytes(
        b"ply\nformat binary_middle_endian 1.0\nelement vertex 1\nend_header\n"
    )
    with pytest.raises(FileFormatError, match="unsupported PLY format"):
        read_ply(tmp_path / "fmt.ply")
    cols = _valid(tmp_path)
    cols["f_rest_0"] = np.zeros(5, np.float32)  # 1 f_rest: no SH degree has that
    with pytest.raises(FileFormatError, match="f_rest"):
        read_ply(write_raw_ply(tmp_path / "rest.ply", cols))
    cols = _valid(tmp_path)
    for i in range(4):
        cols[f"rot_{i}"][2] = 0.0
    with pytest.raises(FileFormatError, match="zero quaternion at vertex 2"):
        read_ply(write_raw_ply(tmp_path / "q0.ply", cols))
