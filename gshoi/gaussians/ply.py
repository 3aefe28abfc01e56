"""Gaussian-splat PLY files: read the 3DGS, 2DGS and gsplat layouts, write the 2DGS layout.

Properties are read *by name* from a numpy structured dtype built from the header (no
plyfile: it is GPL). Supported encodings: ``binary_little_endian``, ``binary_big_endian``
and ``ascii``. Stored values are pre-activation: opacity is a logit, scales are logs, the
quaternion is unnormalised; colour is SH with ``f_rest_*`` ordered all red, then green,
then blue. See ``docs/gaussians.md`` for the layouts.

3DGS files carry three scales: the two largest axes become the surfel plane and the
quaternion is rotated so that the smallest axis is the normal (rotation column 2).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gshoi.errors import FileFormatError, MissingFileError
from gshoi.gaussians.core import Gaussians
from gshoi.io import atomic_path

__all__ = ["read_ply", "read_ply_header", "write_ply"]

log = logging.getLogger(__name__)

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_FORMATS = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "ascii"}
_MAX_HEADER = 1 << 20
_REQUIRED = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1")
_ROT = ("rot_0", "rot_1", "rot_2", "rot_3")
_QUAT_RENORM = 1e-6  # leave float32-unit quaternions bit-identical (exact round trip)


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list[tuple[str, str]]  # (name, numpy type code) for scalars
    lists: list[str]  # names of list properties


@dataclass
class PlyHeader:
    fmt: str  # "<", ">" or "ascii"
    elements: list[PlyElement]
    data_offset: int  # bytes from the file start to the first element's data
    comments: list[str]


def read_ply_header(path: str | Path, raw: bytes | None = None) -> PlyHeader:
    """Parse a PLY header (any element layout)."""
    path = Path(path)
    if raw is None:
        raw = _read_head(path)
    if not raw.startswith(b"ply"):
        raise FileFormatError(f"{path}: not a PLY file (it does not start with 'ply')")
    m = re.search(rb"end_header[ \t]*\r?\n", raw[:_MAX_HEADER])
    if m is None:
        raise FileFormatError(f"{path}: PLY header has no 'end_header' line (truncated or not a PLY file)")
    try:
        text = raw[: m.start()].decode("ascii")
    except UnicodeDecodeError as exc:
        raise FileFormatError(f"{path}: PLY header is not ASCII text") from exc
    fmt = None
    elements: list[PlyElement] = []
    comments: list[str] = []
    for lineno, line in enumerate(text.splitlines()[1:], start=2):
        tok = line.split()
        if not tok:
            continue
        kw = tok[0]
        if kw in ("comment", "obj_info"):
            comments.append(line[len(kw) :].strip())
        elif kw == "format":
            if len(tok) < 2 or tok[1] not in _FORMATS:
                raise FileFormatError(
                    f"{path}: line {lineno}: unsupported PLY format {line!r}; "
                    f"expected one of {sorted(_FORMATS)}"
                )
            fmt = _FORMATS[tok[1]]
        elif kw == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise FileFormatError(f"{path}: line {lineno}: malformed element line {line!r}")
            elements.append(PlyElement(tok[1], int(tok[2]), [], []))
        elif kw == "property":
            if not elements:
                raise FileFormatError(f"{path}: line {lineno}: property before any element")
            el = elements[-1]
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _TYPES or tok[3] not in _TYPES:
                    raise FileFormatError(f"{path}: line {lineno}: unknown list types in {line!r}")
                el.lists.append(tok[4])
            elif len(tok) == 3:
                if tok[1] not in _TYPES:
                    raise FileFormatError(
                        f"{path}: property {tok[2]!r} has unknown type {tok[1]!r} (line {lineno})"
                    )
                if any(n == tok[2] for n, _ in el.properties):
                    raise FileFormatError(f"{path}: property {tok[2]!r} appears twice in {el.name!r}")
                el.properties.append((tok[2], _TYPES[tok[1]]))
            else:
                raise FileFormatError(f"{path}: line {lineno}: malformed property line {line!r}")
        else:
            raise FileFormatError(f"{path}: line {lineno}: unknown PLY header keyword {kw!r}")
    if fmt is None:
        raise FileFormatError(f"{path}: PLY header has no 'format' line")
    return PlyHeader(fmt, elements, m.end(), comments)


def _read_head(path: Path) -> bytes:
    """The first bytes of the file (enough for any header), after the existence checks."""
    if not path.exists():
        raise MissingFileError(f"Gaussian PLY file {path} does not exist")
    if not path.is_file():
        raise FileFormatError(f"{path} is a directory or special file, not a PLY file")
    with path.open("rb") as f:
        head = f.read(min(path.stat().st_size, _MAX_HEADER + 64))
    if not head:
        raise FileFormatError(f"{path}: the file is empty (0 bytes)")
    return head


def _check_size(path: Path, hdr: PlyHeader, size: int, max_gaussians: int) -> None:
    """Refuse, before reading the data, a vertex count beyond the cap or beyond what the file can hold."""
    vert = next((e for e in hdr.elements if e.name == "vertex"), None)
    if vert is None:
        return  # _vertex_table names the problem
    if vert.count > max_gaussians:
        raise FileFormatError(
            f"{path}: element 'vertex' declares {vert.count} Gaussians, more than the limit of "
            f"{max_gaussians} (max_gaussians: pass max_gaussians= or set GSHOI_MAX_GAUSSIANS to read it)"
        )
    if not vert.properties:
        raise FileFormatError(f"{path}: element 'vertex' has no properties; not a Gaussian splat file")
    body = size - hdr.data_offset
    if hdr.fmt == "ascii":
        need = vert.count * 2 * len(vert.properties)  # at least one digit and one separator per value
    else:
        need = vert.count * np.dtype([(n, hdr.fmt + t) for n, t in vert.properties]).itemsize
    if need > body:
        unit = "vertex lines" if hdr.fmt == "ascii" else "bytes of vertex data"
        raise FileFormatError(
            f"{path}: truncated: element 'vertex' declares {vert.count} vertices, which need at least "
            f"{need} bytes, but the file holds only {max(body, 0)} bytes after the header "
            f"(too few {unit})"
        )


def _vertex_table(path: Path, raw: bytes, hdr: PlyHeader) -> np.ndarray:
    """The vertex element as a structured array (fields in native byte order)."""
    names = [e.name for e in hdr.elements]
    if "vertex" not in names:
        raise FileFormatError(f"{path}: no 'vertex' element (elements: {names or 'none'})")
    vi = names.index("vertex")
    vert = hdr.elements[vi]
    if vert.lists:
        raise FileFormatError(f"{path}: vertex element has list properties {vert.lists}; not a splat file")
    if vert.count == 0:
        raise FileFormatError(f"{path}: the vertex element is empty (0 Gaussians)")
    if hdr.fmt == "ascii":
        return _ascii_vertices(path, raw[hdr.data_offset :], hdr, vi)
    offset = hdr.data_offset
    for el in hdr.elements[:vi]:
        if el.lists:
            raise FileFormatError(
                f"{path}: element {el.name!r} with list properties precedes 'vertex' in a binary file; "
                "unsupported (rewrite the file with 'vertex' first)"
            )
        offset += el.count * np.dtype([(n, hdr.fmt + t) for n, t in el.properties]).itemsize
    dtype = np.dtype([(n, hdr.fmt + t) for n, t in vert.properties])
    need = vert.count * dtype.itemsize
    have = len(raw) - offset
    if have < need:
        raise FileFormatError(
            f"{path}: truncated: element 'vertex' declares {vert.count} vertices ({need} bytes) "
            f"but only {max(have, 0)} bytes of vertex data follow"
        )
    table = np.frombuffer(raw, dtype=dtype, count=vert.count, offset=offset)
    return table.astype(dtype.newbyteorder("="))


def _ascii_vertices(path: Path, body: bytes, hdr: PlyHeader, vi: int) -> np.ndarray:
    lines = body.decode("ascii", errors="replace").splitlines()
    lines = [ln for ln in lines if ln.strip()]
    start = sum(e.count for e in hdr.elements[:vi])
    vert = hdr.elements[vi]
    rows = lines[start : start + vert.count]
    if len(rows) < vert.count:
        raise FileFormatError(
            f"{path}: truncated: the header declares {vert.count} vertices but only "
            f"{max(len(rows), 0)} vertex lines follow"
        )
    n_props = len(vert.properties)
    table = np.empty(vert.count, dtype=[(n, "=" + t) for n, t in vert.properties])
    step = max(1, (1 << 16) // n_props)  # rows per chunk: a bounded number of Python strings at once
    for start in range(0, vert.count, step):
        chunk = rows[start : start + step]
        try:
            with np.errstate(all="ignore"):  # "1e999" parses to inf: refused below, by name
                values = np.array([r.split() for r in chunk], dtype=np.float64)
        except ValueError as exc:
            bad = next((i for i, r in enumerate(chunk) if len(r.split()) != n_props), None)
            if bad is not None:
                raise FileFormatError(
                    f"{path}: vertex line {start + bad} has {len(chunk[bad].split())} values, "
                    f"expected {n_props}"
                ) from exc
            raise FileFormatError(f"{path}: vertex data contains non-numeric values ({exc})") from exc
        if values.ndim != 2 or values.shape[1] != n_props:
            raise FileFormatError(f"{path}: vertex lines must hold {n_props} values each")
        for j, (n, t) in enumerate(vert.properties):
            col = values[:, j]
            if np.dtype(t).kind != "f":
                info = np.iinfo(t)
                if not (np.isfinite(col).all() and (col >= info.min).all() and (col <= info.max).all()):
                    raise FileFormatError(f"{path}: vertex property {n!r} holds values outside its type {t}")
            with np.errstate(all="ignore"):
                table[n][start : start + len(chunk)] = col
    return table


def _column(path: Path, table: np.ndarray, name: str, limit: float = np.inf) -> np.ndarray:
    if name not in table.dtype.names:
        raise FileFormatError(
            f"{path}: missing vertex property {name!r} (found: {', '.join(table.dtype.names)}); "
            "expected a 3DGS/2DGS/gsplat Gaussian splat PLY"
        )
    col = table[name]
    if col.dtype.kind != "f":
        raise FileFormatError(
            f"{path}: vertex property {name!r} has type {col.dtype.name}; Gaussian properties must be "
            "float or double"
        )
    with np.errstate(invalid="ignore"):  # random bytes may hold signalling NaNs
        col = col.astype(np.float64)
    bad = ~np.isfinite(col)
    if bad.any():
        raise FileFormatError(
            f"{path}: vertex property {name!r} has {int(bad.sum())} NaN/Inf values "
            f"(first at vertex {int(np.flatnonzero(bad)[0])})"
        )
    big = np.abs(col) > limit
    if big.any():
        i = int(np.flatnonzero(big)[0])
        raise FileFormatError(
            f"{path}: vertex property {name!r} = {col[i]:g} at vertex {i} is beyond the range of the "
            f"requested dtype (±{limit:.3g})"
        )
    return col


def read_ply(
    path: str | Path,
    *,
    quat_order: str = "wxyz",
    dtype: torch.dtype = torch.float32,
    device: str | torch.device | None = None,
    max_gaussians: int | None = None,
) -> Gaussians:
    """Read a 3DGS, 2DGS or gsplat PLY file → activated :class:`Gaussians`.

    Args:
        path: the ``.ply`` file (binary little/big endian or ASCII).
        quat_order: how ``rot_0..3`` are stored: ``"wxyz"`` (3DGS, 2DGS, gsplat) or
            ``"xyzw"`` (some third-party writers).
        dtype, device: of the returned tensors.
        max_gaussians: refuse files with more vertices (default: the ``max_gaussians`` cap of
            :mod:`gshoi.limits`, 10 million, or ``GSHOI_MAX_GAUSSIANS``). The vertex count is
            checked against the cap and the file's size before the data are read.

    Raises:
        FileFormatError: naming the file and property for every malformed input, including
            values that would overflow when activated in ``dtype`` (e.g. a log scale of 1000).
    """
    from gshoi.limits import cap

    path = Path(path)
    if quat_order not in ("wxyz", "xyzw"):
        raise FileFormatError(f"quat_order must be 'wxyz' or 'xyzw', got {quat_order!r}")
    hdr = read_ply_header(path, _read_head(path))
    _check_size(path, hdr, path.stat().st_size, int(cap("max_gaussians", max_gaussians)))
    raw = path.read_bytes()
    hdr = read_ply_header(path, raw)  # the same header, from the same bytes as the data
    table = _vertex_table(path, raw, hdr)
    del raw
    fmax = float(torch.finfo(dtype).max) if dtype.is_floating_point else np.inf
    col = lambda n: _column(path, table, n, fmax)  # noqa: E731
    for n in (*_REQUIRED, *_ROT):
        col(n)  # missing / type / finiteness checks in a fixed order
    _check_log_scales(path, table, dtype)
    names = table.dtype.names
    N = len(table)

    means = np.stack([col("x"), col("y"), col("z")], 1)
    # SH: f_dc_0..2, then f_rest_0..M-1 ordered all R, then G, then B.
    rest_ids = sorted(int(n[7:]) for n in names if re.fullmatch(r"f_rest_\d+", n))
    M = len(rest_ids)
    if rest_ids != list(range(M)):
        raise FileFormatError(f"{path}: f_rest_* properties are not numbered 0…{M - 1} without gaps")
    K = 1 + M // 3
    deg = round(K**0.5) - 1
    if M % 3 or (deg + 1) ** 2 != K:
        raise FileFormatError(
            f"{path}: {M} f_rest_* properties is not 3·((deg+1)²−1) for any SH degree (0, 9, 24, 45, ...)"
        )
    sh = np.empty((N, K, 3))
    sh[:, 0] = np.stack([col(f"f_dc_{c}") for c in range(3)], 1)
    if M:
        rest = np.stack([col(f"f_rest_{i}") for i in range(M)], 1)  # [N, 3·(K−1)]
        sh[:, 1:] = rest.reshape(N, 3, K - 1).transpose(0, 2, 1)

    logit = col("opacity")
    with np.errstate(over="ignore"):  # logit ≪ 0: exp overflows to inf and the opacity to 0, clipped below
        opac = 1.0 / (1.0 + np.exp(-logit))
    # Keep (0, 1) open in float32: a large logit would round to exactly 1.
    hi = float(np.nextafter(np.float32(1.0), np.float32(0.0)))
    opac = np.clip(opac, float(np.finfo(np.float32).tiny), hi)

    q = np.stack([col(n) for n in _ROT], 1)
    if quat_order == "xyzw":
        q = q[:, [3, 0, 1, 2]]
    qn = np.linalg.norm(q, axis=1, keepdims=True)
    if (qn[:, 0] < 1e-12).any():
        raise FileFormatError(
            f"{path}: rot_0..3 is a zero quaternion at vertex {int(np.flatnonzero(qn[:, 0] < 1e-12)[0])}"
        )
    renorm = np.abs(qn - 1.0) > _QUAT_RENORM
    q = np.where(renorm, q / qn, q)

    three = "scale_2" in names
    log_s = np.stack([col("scale_0"), col("scale_1")] + ([col("scale_2")] if three else []), 1)
    if three:
        q, log_s = _surfel_from_3d(q, log_s)
    scales = np.exp(log_s)  # in range: _check_log_scales
    bad = ~np.isfinite(scales) | (scales <= 0)
    if bad.any():
        i = int(np.flatnonzero(bad.any(1))[0])
        raise FileFormatError(
            f"{path}: scale_* (stored as log) activates to {scales[i].tolist()} at vertex {i}; "
            "values must give finite positive scales"
        )
    if "nx" not in names:
        log.debug("%s: no nx/ny/nz (gsplat layout)", path)
    log.info("%s: %d Gaussians, SH degree %d, %s scales", path, N, deg, "3D→2D" if three else "2D")

    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype, device=device)  # noqa: E731
    # float32 casts straight from float64 (one rounding) for the exactness of round trips.
    means32 = means.astype(np.float32) if dtype == torch.float32 else means
    return Gaussians(t(means32), t(q), t(scales), t(opac), t(sh))


def _check_log_scales(path: Path, table: np.ndarray, dtype: torch.dtype) -> None:
    """Each stored ``scale_*`` (a log) must activate to a positive, finite number of ``dtype``."""
    info = torch.finfo(dtype) if dtype.is_floating_point else torch.finfo(torch.float64)
    lo, hi = float(np.log(info.tiny)), float(np.log(info.max))
    for name in ("scale_0", "scale_1", "scale_2"):
        if name not in table.dtype.names:
            continue
        with np.errstate(invalid="ignore"):
            v = table[name].astype(np.float64)
        bad = ~((v >= lo) & (v <= hi))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise FileFormatError(
                f"{path}: vertex property {name!r} = {v[i]:g} at vertex {i} is a log scale whose scale "
                f"e^{v[i]:g} is not a positive finite {str(dtype).replace('torch.', '')} number; log scales "
                f"must lie in [{lo:.1f}, {hi:.1f}]"
            )


def _surfel_from_3d(q: np.ndarray, log_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the two largest of three axes: q [N, 4] (w,x,y,z), log_s [N, 3] → q', log_s' [N, 2].

    With k the smallest axis, the new frame is (c_{k+1}, c_{k+2}, c_k): a cyclic permutation
    of the columns, so still a proper rotation, with the dropped axis as the normal.
    """
    from gshoi import geometry as geo

    k = np.argmin(log_s, axis=1)  # ties: the first
    R = geo.quaternion_to_matrix(torch.as_tensor(q, dtype=torch.float64)).numpy()  # [N, 3, 3]
    cols = np.stack([(k + 1) % 3, (k + 2) % 3, k], 1)  # [N, 3]
    idx = np.arange(len(q))[:, None]
    R2 = R[idx, :, cols].transpose(0, 2, 1)  # columns picked per row
    s2 = log_s[idx, cols[:, :2]]
    q2 = geo.matrix_to_quaternion(torch.as_tensor(R2)).numpy()
    # Keep the stored hemisphere where no permutation happened (k = 2): bit-stable q.
    same = k == 2
    q2[same] = q[same]
    return q2, s2


def write_ply(g: Gaussians, path: str | Path, *, precision: str = "float") -> Path:
    """Write Gaussians in the 2DGS layout, binary little endian.

    Properties: ``x y z nx ny nz f_dc_0..2 f_rest_0..M−1 opacity scale_0 scale_1 rot_0..3``,
    pre-activation (logit opacity, log scales, quaternion w,x,y,z). ``nx ny nz`` hold the
    surfel normals (2DGS writes zeros; readers ignore them). ``precision="double"`` stores
    float64, which makes the round trip bit-exact in the activated values too.
    """
    path = Path(path)
    if g.batch_shape:
        raise FileFormatError(f"write_ply: {path}: cannot write batched Gaussians {g.batch_shape}; pick one")
    if g.num == 0:
        raise FileFormatError(f"write_ply: {path}: refusing to write 0 Gaussians")
    if precision not in ("float", "double"):
        raise FileFormatError(f"write_ply precision must be 'float' or 'double', got {precision!r}")
    g.validate(what=f"write_ply({path})")
    d = lambda t: t.detach().cpu().to(torch.float64).numpy()  # noqa: E731
    N, K = g.num, g.sh.shape[-2]
    sh = d(g.sh)
    o = d(g.opacities)
    cols: dict[str, np.ndarray] = {}
    for i, n in enumerate("xyz"):
        cols[n] = d(g.means)[:, i]
    normals = d(g.normals)
    for i, n in enumerate(("nx", "ny", "nz")):
        cols[n] = normals[:, i]
    for c in range(3):
        cols[f"f_dc_{c}"] = sh[:, 0, c]
    rest = sh[:, 1:].transpose(0, 2, 1).reshape(N, 3 * (K - 1))
    for i in range(rest.shape[1]):
        cols[f"f_rest_{i}"] = rest[:, i]
    cols["opacity"] = np.log(o) - np.log1p(-o)
    ls = np.log(d(g.scales))
    cols["scale_0"], cols["scale_1"] = ls[:, 0], ls[:, 1]
    q = d(g.quats)
    for i in range(4):
        cols[f"rot_{i}"] = q[:, i]
    code, name = ("<f4", "float") if precision == "float" else ("<f8", "double")
    table = np.empty(N, dtype=[(n, code) for n in cols])
    for n, v in cols.items():
        table[n] = v
    header = ["ply", "format binary_little_endian 1.0", "comment written by gshoi (2DGS layout)"]
    header += [f"element vertex {N}"] + [f"property {name} {n}" for n in cols] + ["end_header"]
    with atomic_path(path) as tmp, tmp.open("wb") as fh:  # a reader never sees a partial PLY
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(table.tobytes())
    log.info("wrote %d Gaussians to %s", N, path)
    return path
