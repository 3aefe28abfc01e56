"""Structure-aware mutators by file format: npz/npy, PLY, pickles, safetensors."""

from __future__ import annotations

import contextlib
import functools
import io
import json
import pickle
import struct
import warnings
import zipfile
from typing import Any

import numpy as np

from gshoi.testing.fuzz.base import Edit, FileMutator, Rng
from gshoi.testing.fuzz.mutators import json_mutator, shared_bomb, yaml_mutator


# ============================================================================ npz / npy
def npy_bytes(a: Any) -> bytes:
    """``a`` as a .npy payload (object arrays are pickled, as ``np.save(allow_pickle=True)`` does)."""
    f = io.BytesIO()
    np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=True)
    return f.getvalue()


def npz_bytes(members: dict[str, Any], *, compress: bool = False) -> bytes:
    """An .npz archive of ``members`` (arrays, or raw ``bytes`` payloads written as they are)."""
    buf = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", method) as z:
        for k, v in members.items():
            name = k if k.endswith(".npy") or (isinstance(v, bytes) and "." in k) else k + ".npy"
            z.writestr(name, v if isinstance(v, bytes) else npy_bytes(v))
    return buf.getvalue()


def _npz_members(b: bytes) -> dict[str, np.ndarray] | None:
    try:
        with zipfile.ZipFile(io.BytesIO(b)) as z:
            if sum(i.file_size for i in z.infolist()) > 8 << 20:
                return None  # a bomb from an earlier edit: decoding it would make a huge input
            from gshoi.io import read_npy  # checks each header against its size before allocating

            out = {}
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    return None
                with z.open(info) as f:
                    out[info.filename[:-4]] = read_npy(f, info.file_size, info.filename)
            return out
    except Exception:  # a mutated archive: structure mutators do not apply
        return None


def lying_header(shape: tuple, dtype: str = "<f4", data: bytes = b"\x00" * 64) -> bytes:
    """A .npy payload whose header declares ``shape`` but which holds only ``data``."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    f = io.BytesIO()
    np.lib.format.write_array_header_1_0(f, header)
    return f.getvalue() + data


@functools.lru_cache(maxsize=32)
def bomb_archive(mib: int, name: str) -> bytes:
    """A deflated zip whose one member ``name`` is a .npy of ``mib`` MiB of float32 zeros (~1000× smaller)."""
    n = mib * (1 << 20) // 4
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (n,)})
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z, z.open(name, "w", force_zip64=True) as f:
        f.write(header.getvalue())
        chunk = bytes(1 << 20)
        for _ in range(mib):
            f.write(chunk)
    return buf.getvalue()


def _array_variant(a: np.ndarray, rng: Rng) -> tuple[Any, str]:
    """A wrong version of array ``a``: dtype, shape, values or kind."""
    choice = int(rng.integers(16))
    if choice == 0:
        return np.full(a.shape, "abc"), "strings"
    if choice == 1:
        obj = np.empty(max(1, min(a.size, 3)), dtype=object)
        obj[:] = [{"x": 1}] * len(obj)
        return obj, "an object array"
    if choice == 2:
        return np.array(1.5), "a 0-d scalar"
    if choice == 3:
        return np.arange(3), "a short integer array"
    if choice == 4 and a.dtype.kind == "f" and a.size:
        v = a.copy()
        flat = v.reshape(-1)
        bad = [np.nan, np.inf, -np.inf, 1e30, -1e30, np.finfo(v.dtype).max][int(rng.integers(6))]
        flat[rng.integers(flat.size, size=int(rng.integers(1, 4)))] = bad
        return v, f"{bad} values"
    if choice == 5:
        kinds = ("<i8", "|i1", "|b1", "<c16", "<f2", "<u8", "<U8", "|S8", "<M8[s]", "|V8")
        dt = kinds[int(rng.integers(len(kinds)))]
        with contextlib.suppress(Exception):
            return a.astype(dt), f"dtype {dt}"
        return np.zeros(a.shape, dtype=dt), f"dtype {dt} (zeros)"
    if choice == 6:
        return np.zeros(a.shape, dtype=[("a", "<f4"), ("b", "<i4")]), "a structured dtype"
    if choice == 7 and a.ndim:
        return a[:0], "no rows"
    if choice == 8 and a.ndim and len(a) > 1:
        return a[:-1], "one row fewer"
    if choice == 9:
        return a[None], "an extra axis"
    if choice == 10:
        return a.reshape(-1), "flattened"
    if choice == 11 and a.ndim >= 2:
        return np.ascontiguousarray(a.T), "transposed"
    if choice == 12 and a.dtype.kind in "fiu":
        return a.astype(a.dtype.newbyteorder(">")), "big endian (valid)"
    if choice == 13 and a.dtype.kind in "fiu":
        return np.asfortranarray(a), "Fortran order (valid)"
    if choice == 14:
        return np.array(["a", "b"]), "a string array"
    return np.array(None, dtype=object), "a 0-d object (None)"


def _npz_mutator(b: bytes, rng: Rng) -> Edit | None:
    members = _npz_members(b)
    if not members:
        return None
    keys = sorted(members)
    key = keys[int(rng.integers(len(keys)))]
    r = rng.random()
    out: dict[str, Any] = dict(members)
    if r < 0.55:
        out[key], how = _array_variant(members[key], rng)
    elif r < 0.62:
        del out[key]
        how = "drop the member"
    elif r < 0.66:
        out["unknown_fuzz_member"] = np.zeros(3)
        return npz_bytes(out), "add an unknown member", None
    elif r < 0.74:
        a = members[key]
        big = (10**12, *a.shape[1:]) if a.ndim else (10**12,)
        if rng.random() < 0.5:
            big = (max(1, len(a)) * 10**6, *a.shape[1:]) if a.ndim else (10**8,)
        out[key] = lying_header(big, a.dtype.str if a.dtype.kind in "fiu" else "<f4")
        how = f"header declares shape {big} over 64 bytes"
    elif r < 0.80:
        out[key] = lying_header((3,), "|O", pickle.dumps(np.array([1, 2, 3], dtype=object), protocol=2))
        how = "a pickled object payload"
    elif r < 0.84:
        out[key] = lying_header((2, 2), "<f4", b"\x00" * 4)
        how = "payload shorter than the header's shape"
    elif r < 0.88:
        mib = int(rng.choice([80, 160]))
        buf = io.BytesIO(bomb_archive(mib, key + ".npy"))
        with zipfile.ZipFile(buf, "a") as z:
            for k, v in members.items():
                if k != key:
                    z.writestr(k + ".npy", npy_bytes(v))
        return buf.getvalue(), f"zip bomb: {mib} MiB member {key}", key
    elif r < 0.92:
        return npz_bytes(out, compress=True), "compressed archive (valid)", None
    else:
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "Duplicate name"
            for k, v in out.items():
                z.writestr(k + ".npy", npy_bytes(v))
            z.writestr(key + ".npy", npy_bytes(np.array("dup")))
        return buf.getvalue(), "duplicate member", key
    return npz_bytes(out), f"{key}: {how}", key


def _npy_mutator(b: bytes, rng: Rng) -> Edit | None:
    from gshoi.io import read_npy

    try:
        a = read_npy(io.BytesIO(b), len(b), "<fuzz>")
    except Exception:
        a = None
    r = rng.random()
    if a is not None and r < 0.5:
        v, how = _array_variant(a, rng)
        return npy_bytes(v), how, None
    if r < 0.7:
        big = (10**12, 3) if rng.random() < 0.5 else (10**7, 48)
        return lying_header(big), f"header declares {big}", None
    if r < 0.8:
        return lying_header((4,), "|O", b"cos\nsystem\n(S'true'\ntR."), "forbidden pickle payload", None
    if r < 0.9:
        head = b[:128].replace(b"False", b"True ") if rng.random() < 0.5 else b[:128].replace(b"<f", b"|O")
        return head + b[128:], "header edit", None
    return b"\x93NUMPY\x03\x00" + struct.pack("<I", 2**31) + b"{}", "huge header length", None


# ============================================================================ PLY
def _ply_split(b: bytes) -> tuple[list[str], bytes] | None:
    i = b.find(b"end_header\n")
    if i < 0 or not b.startswith(b"ply"):
        return None
    try:
        return b[:i].decode("ascii").splitlines(), b[i + len("end_header\n") :]
    except UnicodeDecodeError:
        return None


def _ply_join(lines: list[str], body: bytes) -> bytes:
    return ("\n".join(lines) + "\nend_header\n").encode("ascii", "replace") + body


def _ply_header_mutator(b: bytes, rng: Rng) -> Edit | None:
    parts = _ply_split(b)
    if parts is None:
        return None
    lines, body = parts
    props = [i for i, ln in enumerate(lines) if ln.startswith("property")]
    elem = next((i for i, ln in enumerate(lines) if ln.startswith("element vertex")), None)
    fmt = next((i for i, ln in enumerate(lines) if ln.startswith("format")), None)
    if not props or elem is None or fmt is None:
        return None
    p = props[int(rng.integers(len(props)))]
    pname = lines[p].split()[-1]
    op = int(rng.integers(12))
    if op == 0:
        count = ["0", "-1", "1", "10", "1000000000000", str(2**64), "1e3", "abc", "", "3.5"][
            int(rng.integers(10))
        ]
        lines[elem] = f"element vertex {count}"
        return _ply_join(lines, body), f"vertex count {count!r}", "vertex"
    if op == 1:
        n = int(lines[elem].split()[-1]) if lines[elem].split()[-1].isdigit() else 1
        lines[elem] = f"element vertex {n + int(rng.choice([-1, 1, 7]))}"
        return _ply_join(lines, body), "vertex count off by a few", "vertex"
    if op == 2:
        t = [
            "char",
            "uchar",
            "short",
            "int",
            "uint",
            "double",
            "float128",
            "list uchar int",
            "",
            "float float",
        ]
        new = t[int(rng.integers(len(t)))]
        lines[p] = f"property {new} {pname}".replace("  ", " ")
        return _ply_join(lines, body), f"property {pname} as {new!r}", None  # the layout shifts
    if op == 3:
        lines.insert(p, lines[p])
        return _ply_join(lines, body), f"duplicate property {pname}", pname
    if op == 4:
        del lines[p]
        return _ply_join(lines, body), f"delete property {pname}", None
    if op == 5 and len(props) > 1:
        q = props[int(rng.integers(len(props)))]
        lines[p], lines[q] = lines[q], lines[p]
        return _ply_join(lines, body), "swap two property lines", None
    if op == 6:
        lines[p] = lines[p].rsplit(" ", 1)[0] + " renamed_fuzz"
        return _ply_join(lines, body), f"rename property {pname}", None
    if op == 7:
        new = ["format ascii 1.0", "format binary_big_endian 1.0", "format binary_little_endian 2.0",
               "format foo 1.0", "format"][int(rng.integers(5))]  # fmt: skip
        lines[fmt] = new
        return _ply_join(lines, body), f"format line {new!r}", None
    if op == 8:
        lines[elem:elem] = [
            f"element face {int(rng.choice([0, 3, 10**9]))}",
            "property list uchar int vertex_indices",
        ]
        return _ply_join(lines, body), "a face element before the vertices", None
    if op == 9:
        lines.insert(elem + 1 if rng.random() < 0.5 else elem, lines[elem])
        return _ply_join(lines, body), "duplicate vertex element line", "vertex"
    if op == 10:
        text = "\n".join(lines).encode() + b"\nend_headr\n" + body
        return text, "misspelt end_header", None
    lines.insert(1, "comment " + "é" * int(rng.integers(1, 100)))
    return ("\n".join(lines) + "\nend_header\n").encode("utf-8") + body, "non-ASCII comment", None


def _ply_value_mutator(b: bytes, rng: Rng) -> Edit | None:
    """Set one property of a few vertices to NaN/Inf/1e30, a huge logit or log scale, or zero a quaternion."""
    from gshoi.gaussians.ply import read_ply_header

    try:
        hdr = read_ply_header("<fuzz>", b)
    except Exception:
        return None
    vert = next((e for e in hdr.elements if e.name == "vertex"), None)
    if vert is None or not vert.properties or vert.lists or vert.count < 1 or hdr.elements[0] is not vert:
        return None
    names = [n for n, _ in vert.properties]
    choice = int(rng.integers(5))
    scales = [n for n in names if n.startswith("scale_")]
    if choice == 0 and "opacity" in names:
        name, value = "opacity", float(rng.choice([1e4, -1e4, 1e30, -1e30, 800.0, -800.0]))
    elif choice == 1 and scales:
        name, value = (
            scales[int(rng.integers(len(scales)))],
            float(rng.choice([100.0, 1000.0, -1000.0, -104.0])),
        )
    elif choice == 2 and "rot_0" in names:
        name, value = "rot_*", 0.0
    else:
        name = names[int(rng.integers(len(names)))]
        value = float(rng.choice([np.nan, np.inf, -np.inf, 1e30, -1e30, 1e300]))
    rows = rng.integers(vert.count, size=int(rng.integers(1, 4)))
    targets = [n for n in names if n.startswith("rot_")] if name == "rot_*" else [name]
    if hdr.fmt == "ascii":
        lines = b[hdr.data_offset :].split(b"\n")
        for r in rows:
            toks = lines[int(r)].split()
            for t in targets:
                toks[names.index(t)] = repr(value).encode()
            lines[int(r)] = b" ".join(toks)
        edited = b[: hdr.data_offset] + b"\n".join(lines)
        return edited, f"{name} = {value} at {len(rows)} vertices", name.replace("rot_*", "rot_")
    dtype = np.dtype([(n, hdr.fmt + t) for n, t in vert.properties])
    table = np.frombuffer(b, dtype=dtype, count=vert.count, offset=hdr.data_offset).copy()
    for t in targets:
        with np.errstate(over="ignore", invalid="ignore"):
            if table.dtype[t].kind != "f":
                return None
            table[t][rows] = value
    end = hdr.data_offset + table.nbytes
    edited = b[: hdr.data_offset] + table.tobytes() + b[end:]
    return edited, f"{name} = {value} at {len(rows)} vertices", name.replace("rot_*", "rot_")


# ============================================================================ pickles
class _Reduce:
    """Pickles as ``func(*args)`` with an optional state: crafts payloads for the unpickler."""

    def __init__(self, func: Any, args: tuple, state: Any = None) -> None:
        self.func, self.args, self.state = func, args, state

    def __reduce__(self):
        return (self.func, self.args) if self.state is None else (self.func, self.args, self.state)


def _deep_list_pickle(depth: int) -> bytes:
    """A pickle of lists nested ``depth`` deep (built with opcodes: pickle.dumps would recurse)."""
    return b"\x80\x02" + b"]" * depth + b"a" * (depth - 1) + b"."


def _pickle_payload(rng: Rng, base: dict | None) -> tuple[bytes, str]:
    """A crafted pickle: forbidden globals, bombs, absurd lengths, lying arrays."""
    choice = int(rng.integers(8))
    if choice == 0:
        return b"cos\nsystem\n(S'true'\ntR.", "forbidden global os.system"
    if choice == 1:
        return b"cbuiltins\neval\n(S'1'\ntR.", "forbidden global builtins.eval"
    if choice == 2:
        d = dict(base or {})
        d["kintree_table" if base else "x"] = shared_bomb(int(rng.choice([30, 45])))
        return pickle.dumps(d, protocol=2), "shared-reference bomb"
    if choice == 3:
        return _deep_list_pickle(int(rng.choice([2000, 50_000]))), "deeply nested lists"
    if choice == 4:
        return b"\x80\x04\x8d" + struct.pack("<Q", 2**62) + b"abc.", "string opcode claiming 2^62 bytes"
    if choice == 5:
        import numpy.core.multiarray as _ma  # noqa: F401  (the path old MANO pickles use)

        state = (1, (10**12,), np.dtype("<f8"), False, b"\x00" * 8)
        obj = _Reduce(np.core.multiarray._reconstruct, (np.ndarray, (0,), b"b"), state)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return pickle.dumps({"v_template": obj}, protocol=2), "array state declaring 10^12 elements"
    if choice == 6:
        import scipy.sparse

        d = dict(base or {})
        shape = [(10**6, 10**6), (16, 10**7), (10**5, 778)][int(rng.integers(3))]
        d["J_regressor"] = scipy.sparse.csc_matrix(shape)
        return pickle.dumps(d, protocol=2), f"sparse J_regressor of shape {shape}"
    return pickle.dumps([1, 2, 3], protocol=2), "a list, not a dict"


def _value_variant(v: Any, rng: Rng) -> tuple[Any, str]:
    if isinstance(v, np.ndarray):
        return _array_variant(v, rng)
    choice = int(rng.integers(5))
    return [(None, "None"), ("abc", "a string"), ([1, 2], "a list"), ({"a": 1}, "a dict"),
            (np.float64(np.nan), "NaN")][choice]  # fmt: skip


def _pickle_mutator(b: bytes, rng: Rng) -> Edit | None:
    from gshoi.hand.safe_pickle import safe_loads_pickle

    try:
        data = safe_loads_pickle(b)
    except Exception:
        data = None
    if not isinstance(data, dict) or rng.random() < 0.25:
        payload, how = _pickle_payload(rng, data if isinstance(data, dict) else None)
        return payload, how, None
    keys = sorted(map(str, data))
    key = keys[int(rng.integers(len(keys)))]
    out = dict(data)
    r = rng.random()
    if r < 0.15:
        del out[key]
        how = "drop"
    elif r < 0.2:
        out["unknown_fuzz_key"] = np.zeros(3)
        return pickle.dumps(out, protocol=2), "add an unknown key", None
    else:
        v = out[key]
        if hasattr(v, "toarray"):
            v = v.toarray()
        out[key], how = _value_variant(v, rng)
    return pickle.dumps(out, protocol=2), f"{key}: {how}", key


# ============================================================================ safetensors
def _st_split(b: bytes) -> tuple[dict, bytes] | None:
    if len(b) < 8:
        return None
    (n,) = struct.unpack("<Q", b[:8])
    if n > len(b) - 8:
        return None
    try:
        return json.loads(b[8 : 8 + n]), b[8 + n :]
    except (ValueError, RecursionError):
        return None


def _st_join(header: dict, data: bytes) -> bytes:
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data


def _safetensors_mutator(b: bytes, rng: Rng) -> Edit | None:
    parts = _st_split(b)
    if parts is None:
        return None
    header, data = parts
    names = sorted(k for k in header if k != "__metadata__")
    if not names:
        return None
    name = names[int(rng.integers(len(names)))]
    entry = header[name]
    op = int(rng.integers(7))
    if op == 0:
        entry["dtype"] = ["F64", "F16", "I8", "BOOL", "XX", "U8"][int(rng.integers(6))]
        how = f"dtype {entry['dtype']}"
    elif op == 1:
        entry["shape"] = [[10**12], [0], [], [*entry["shape"], 1], [-1]][int(rng.integers(5))]
        how = f"shape {entry['shape']}"
    elif op == 2:
        a, z = entry["data_offsets"]
        entry["data_offsets"] = [[z, a], [a, a + 10**12], [0, z - a], [a + 1, z + 1]][int(rng.integers(4))]
        how = f"offsets {entry['data_offsets']}"
    elif op == 3:
        del header[name]
        how = "drop the tensor"
    elif op == 4:
        header[name + ".fuzz"] = dict(entry)
        return _st_join(header, data), "duplicate a tensor under a new name", None
    elif op == 5 and entry.get("dtype") == "F32":
        a, z = entry["data_offsets"]
        buf = bytearray(data)
        bad = float(rng.choice([np.nan, np.inf, -np.inf, 1e30]))
        k = a + 4 * int(rng.integers(max(1, (z - a) // 4)))
        buf[k : k + 4] = struct.pack("<f", bad)
        return _st_join(header, bytes(buf)), f"{name}: a {bad} weight", name
    else:
        n = [0, 7, 2**40, 2**64 - 1][int(rng.integers(4))]
        text = b[8 : 8 + struct.unpack("<Q", b[:8])[0]]
        return struct.pack("<Q", n) + text + data, f"header length {n}", None
    return _st_join(header, data), f"{name}: {how}", name


#: Structure-aware mutators by file suffix (the byte mutators apply to every file).
FORMAT_MUTATORS: dict[str, tuple[FileMutator, ...]] = {
    ".npz": (_npz_mutator,),
    ".npy": (_npy_mutator,),
    ".ply": (_ply_header_mutator, _ply_value_mutator),
    ".json": (json_mutator,),
    ".yaml": (yaml_mutator,),
    ".yml": (yaml_mutator,),
    ".pkl": (_pickle_mutator,),
    ".pickle": (_pickle_mutator,),
    ".safetensors": (_safetensors_mutator,),
}
