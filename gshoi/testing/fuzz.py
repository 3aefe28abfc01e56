"""Fuzzing gshoi's file loaders: mutators, a per-input runner and its outcome checks.

A loader is a :class:`Target`: a name, a function that loads a path, the valid files it
starts from (its *seeds*, :class:`Sample`) and a validator of what a successful load
returned. :func:`generate` derives inputs from the seeds with the mutators below (a
seeded ``numpy`` generator: the same seed gives the same inputs) and :func:`run_target`
loads each one and classifies it (:func:`run_one`):

* ``ok``: the loader returned and the validator accepted the result (finite, well-formed);
* ``refused``: the loader raised a :class:`~gshoi.errors.GshoiError` whose message names
  the file (and the field the mutation touched, when the mutator knows it) and never
  advises unsafe loading (:data:`BANNED_PHRASES`);
* ``failure``: anything else: another exception type, a bad message, a rejected result,
  a timeout (each input has a time budget, enforced with ``SIGALRM`` where possible and
  measured always), a numpy ``RuntimeWarning`` (overflow, invalid value) or an allocation
  beyond what the file's size justifies: the peak of ``tracemalloc`` (numpy and Python
  objects) and of the resident set (``VmHWM``, torch's allocations too) above
  ``max(alloc_floor, alloc_factor × file bytes)``.

Mutators work on bytes (truncation, bit flips, spliced and interesting integers, an empty
file) and, by file suffix, on structure: ``.npz``/``.npy`` members (dtypes, shapes, NaN/Inf/
1e30, object arrays, headers that lie, zip bombs), PLY headers and values, JSON and YAML
trees (wrong types, absurd numbers, deep nesting, alias bombs), pickles (MANO dicts, shared
references, forbidden globals) and safetensors headers. Structured mutations record the
field they touched; a refusal of such an input must name that field.

This module is part of the core: it imports neither ``sim`` nor ``hardware`` (their loaders
are wired as targets by their tests and by ``bench/reliability_loaders.py``) and no test
framework. The core's own targets are in :mod:`gshoi.testing.fuzz_targets`.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import dataclasses
import functools
import io
import json
import math
import os
import pickle
import re
import shutil
import signal
import struct
import tempfile
import threading
import time
import tracemalloc
import warnings
import zipfile
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gshoi.errors import GshoiError

__all__ = [
    "BANNED_PHRASES",
    "BYTE_MUTATORS",
    "FORMAT_MUTATORS",
    "Outcome",
    "Sample",
    "Target",
    "assert_clean",
    "check_message",
    "file_seeds",
    "finite_tree",
    "generate",
    "npz_bytes",
    "run_one",
    "run_target",
    "summarize",
]

#: Phrases an error message must never contain: they advise loading untrusted data unsafely.
BANNED_PHRASES = ("allow_pickle", "load it unsafely", "trust the file", "unsafely")
#: Inputs smaller than this count as this size in ``worst_peak_alloc_ratio``.
RATIO_MIN_BYTES = 64 << 10
#: Longest acceptable error message (a message that dumps a whole input is a bug too).
MAX_MESSAGE = 2000

Rng = np.random.Generator
#: A file mutator: (content, rng) → (new content, what it did, field it touched or None) or None.
Edit = tuple[bytes, str, str | None]
FileMutator = Callable[[bytes, Rng], Edit | None]


# ============================================================================ data
@dataclass(frozen=True)
class Sample:
    """One input: files by relative path; the loader gets ``entry`` (a file) or, if "", the directory."""

    files: dict[str, bytes]
    entry: str = ""
    how: str = "seed"
    field: str | None = None  # the field a structured mutation touched: a refusal must name it
    edits: int = 0  # mutations applied (the field is only known for exactly one)

    @property
    def size(self) -> int:
        return sum(len(b) for b in self.files.values())


@dataclass
class Target:
    """A loader under test.

    load: path → result (raises GshoiError to refuse). seeds: () → valid samples (each must
    load ``ok``). validate: result → None, raising (any exception) if the result is not valid,
    finite data. mutators: extra file mutators by suffix, on top of :data:`FORMAT_MUTATORS`.
    """

    name: str
    load: Callable[[Path], Any]
    seeds: Callable[[], Sequence[Sample]]
    validate: Callable[[Any], None] | None = None
    mutators: dict[str, Sequence[FileMutator]] = field(default_factory=dict)
    budget_s: float = 5.0


@dataclass
class Outcome:
    kind: str  # "ok" | "refused" | "failure"
    how: str
    size: int
    seconds: float = 0.0
    peak_bytes: int = 0
    error: str | None = None  # exception type
    message: str = ""
    problem: str | None = None  # why a failure is one

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ============================================================================ byte mutators
_INTERESTING = (0, 1, 0x7F, 0x80, 0xFF, 0x7FFF, 0xFFFF, 2**31 - 1, 2**32 - 1, 2**63 - 1, 10**12, 2**64 - 1)


def _truncate(b: bytes, rng: Rng) -> Edit | None:
    if not b:
        return None
    k = int(rng.integers(0, len(b))) if rng.random() < 0.7 else max(0, len(b) - int(rng.integers(1, 64)))
    return b[:k], f"truncate to {k} of {len(b)} bytes", None


def _empty(b: bytes, rng: Rng) -> Edit | None:
    return b"", "empty file", None


def _region(b: bytes, rng: Rng) -> int:
    """Where to edit: anywhere, or (half the time) the first KiB, where the headers are."""
    return len(b) if rng.random() < 0.5 else min(len(b), 1024)


def _flip_bits(b: bytes, rng: Rng) -> Edit | None:
    if not b:
        return None
    a, n, r = bytearray(b), int(rng.integers(1, 9)), _region(b, rng)
    for _ in range(n):
        a[int(rng.integers(r))] ^= 1 << int(rng.integers(8))
    return bytes(a), f"flip {n} bits", None


def _overwrite(b: bytes, rng: Rng) -> Edit | None:
    if not b:
        return None
    i, n = int(rng.integers(_region(b, rng))), int(rng.integers(1, 17))
    fill = [b"\x00" * n, b"\xff" * n, rng.bytes(n)][int(rng.integers(3))]
    return b[:i] + fill + b[i + n :], f"overwrite {n} bytes at {i}", None


def _insert(b: bytes, rng: Rng) -> Edit | None:
    i, n = int(rng.integers(len(b) + 1)), int(rng.integers(1, 65))
    return b[:i] + rng.bytes(n) + b[i:], f"insert {n} random bytes at {i}", None


def _delete(b: bytes, rng: Rng) -> Edit | None:
    if len(b) < 2:
        return None
    i = int(rng.integers(_region(b, rng)))
    n = int(rng.integers(1, 257))
    return b[:i] + b[i + n :], f"delete {n} bytes at {i}", None


def _duplicate(b: bytes, rng: Rng) -> Edit | None:
    if not b:
        return None
    i = int(rng.integers(len(b)))
    n = int(rng.integers(1, 257))
    return b[: i + n] + b[i : i + n] + b[i + n :], f"duplicate {n} bytes at {i}", None


def _interesting_int(b: bytes, rng: Rng) -> Edit | None:
    if not b:
        return None
    width = int(rng.choice([1, 2, 4, 8]))
    v = int(rng.choice(_INTERESTING)) % (1 << (8 * width))
    i = int(rng.integers(max(1, min(len(b), 1024) - width + 1)))
    packed = v.to_bytes(width, "little" if rng.random() < 0.7 else "big")
    return b[:i] + packed + b[i + width :], f"write {width}-byte int {v} at {i}", None


#: Mutators that apply to any file.
BYTE_MUTATORS: tuple[FileMutator, ...] = (
    _truncate,
    _empty,
    _flip_bits,
    _overwrite,
    _insert,
    _delete,
    _duplicate,
    _interesting_int,
)


# ============================================================================ tree mutators (JSON, YAML)
_NASTY: tuple[Any, ...] = (
    None, True, False, 0, -1, 1, 2**31, 2**63, 10**12, -(10**12), 10**30, 10**400, 0.5, -0.0, 1e-320,
    1e30, -1e30, 1e308, float("nan"), float("inf"), float("-inf"), "", "x", "nan", "1e30",
    "../../escape", "a/b", "é\u2603", "\x00", [], [None], [1, 2, 3], ["a"], {}, {"x": 1},
    [[1, 2], [3]], [1e30, 1e30, 1e30], [float("nan")] * 3,
)  # fmt: skip


def _paths(tree: Any, limit: int = 4000) -> list[tuple]:
    """Paths (tuples of keys and indices) of the nodes of a JSON-like tree, breadth first."""
    out: list[tuple] = [()]
    queue: collections.deque[tuple[tuple, Any]] = collections.deque([((), tree)])
    seen: set[int] = set()
    while queue and len(out) < limit:
        path, node = queue.popleft()
        if id(node) in seen:
            continue
        seen.add(id(node))
        items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
        for k, v in items:
            out.append((*path, k))
            queue.append(((*path, k), v))
    return out


def _get(tree: Any, path: tuple) -> Any:
    for k in path:
        tree = tree[k]
    return tree


def _leaf_name(path: tuple) -> str | None:
    """The field a path names: its last string key (``joints[3].lower`` → ``lower``)."""
    for k in reversed(path):
        if isinstance(k, str):
            return k
    return None


def _nasty(rng: Rng) -> Any:
    return copy.deepcopy(_NASTY[int(rng.integers(len(_NASTY)))])


def _bomb(depth: int = 9, width: int = 9) -> list:
    """A billion-laughs structure: ``width ** depth`` leaves from ``depth × width`` references."""
    x: Any = ["lol"] * width
    for _ in range(depth - 1):
        x = [x] * width
    return x


def _shared_bomb(depth: int = 40) -> list:
    """A binary DAG of ``2 ** depth`` leaves: each level holds the one below twice."""
    x: Any = [0.0]
    for _ in range(depth):
        x = [x, x]
    return x


def mutate_tree(tree: Any, rng: Rng, *, aliases: bool = True) -> tuple[Any, str, str | None]:
    """One structural edit of a JSON-like tree (a copy): → (tree, what, field). ``aliases``: the
    format keeps shared references (YAML anchors), so an alias bomb stays small."""
    tree = copy.deepcopy(tree)
    paths = _paths(tree)
    path = paths[int(rng.integers(len(paths)))]
    name = _leaf_name(path)
    op = int(rng.integers(9))
    parent = _get(tree, path[:-1]) if path else None
    if not path:
        return _nasty(rng), "replace the whole document", None
    key = path[-1]
    node = parent[key]
    where = "/".join(map(str, path))
    if op == 0 and isinstance(parent, dict):
        del parent[key]
        return tree, f"delete {where}", name
    if op == 1 and isinstance(node, dict):
        node["unknown_fuzz_key"] = 1
        return tree, f"add an unknown key under {where}", "unknown_fuzz_key"
    if op == 2 and aliases:
        parent[key] = _bomb()
        return tree, f"alias bomb at {where}", name
    if op == 2:
        parent[key] = [0] * 5000
        return tree, f"a list of 5,000 zeros at {where}", name
    if op == 3 and isinstance(node, int | float) and not isinstance(node, bool):
        factor = [1e6, -1.0, 1e30, 0.0, 1e-30][int(rng.integers(5))]
        parent[key] = node * factor
        return tree, f"scale {where} by {factor}", name
    if op == 4 and isinstance(node, list) and node:
        choice = int(rng.integers(3))
        if choice == 0:
            node.pop(int(rng.integers(len(node))))
        elif choice == 1:
            node.append(copy.deepcopy(node[-1]))
        else:
            node.clear()
        return tree, f"resize list {where}", name
    if op == 5:
        parent[key] = [node]
        return tree, f"wrap {where} in a list", name
    if op == 6 and isinstance(node, int | float | bool) and not isinstance(node, bool):
        parent[key] = str(node)
        return tree, f"{where} as a string", name
    parent[key] = _nasty(rng)
    return tree, f"set {where} = {parent[key]!r:.40}", name


def _splice_text(text: str, rng: Rng, tokens: Sequence[str]) -> tuple[str, str]:
    """Replace one scalar-looking token of a text document by a nasty token."""
    spans = [m.span() for m in re.finditer(r"[-+\w.]+", text)]
    if not spans:
        return text + tokens[0], "append a token"
    a, b = spans[int(rng.integers(len(spans)))]
    tok = tokens[int(rng.integers(len(tokens)))]
    return text[:a] + tok + text[b:], f"token {text[a:b]!r:.30} → {tok!r:.30}"


_TEXT_TOKENS = (
    "nan", ".nan", "NaN", "-inf", ".inf", "Infinity", "1e30", "1e309", "-1", "0", "9" * 5000,
    "[" * 5000 + "]" * 5000, "null", "~", "true", '"', "'", "\t", "é", "\ufeff", "\x00", "{", "}",
)  # fmt: skip


def _json_mutator(b: bytes, rng: Rng) -> Edit | None:
    try:
        tree = json.loads(b)
    except (ValueError, RecursionError):
        return None
    r = rng.random()
    if r < 0.75:
        t, how, name = mutate_tree(tree, rng, aliases=False)
        try:
            text = json.dumps(t, indent=1)
        except (ValueError, RecursionError):
            return None
        return text.encode(), how, name
    if r < 0.85:
        deep = "[" * 100_000 + "]" * 100_000
        text = b.decode(errors="replace")
        i = text.find(":")
        if i < 0:
            return deep.encode(), "deeply nested document", None
        j = i + 1 + len(text[i + 1 :]) - len(text[i + 1 :].lstrip())
        end = re.search(r"[,}\]\n]", text[j:])
        stop = j + (end.start() if end else 0)
        return (text[:j] + deep + text[stop:]).encode(), "deeply nested value", None
    text, how = _splice_text(b.decode(errors="replace"), rng, _TEXT_TOKENS)
    return text.encode(), how, None


def _yaml_dump(tree: Any) -> str:
    import yaml

    dumper = getattr(yaml, "CSafeDumper", None) or yaml.SafeDumper
    return yaml.dump(tree, Dumper=dumper, sort_keys=False, allow_unicode=True, width=1000)


_YAML_EXTRA = (
    "!!python/object/apply:os.system ['true']", "!!binary AAAA", "2001-12-14", "!!set {a, b}",
    "*undefined_alias", "&a [1, *a]", "<<: *x", "? [a, b]\n: c", "!!float 'nan'", "0x7fffffffffffffff",
)  # fmt: skip


def _yaml_mutator(b: bytes, rng: Rng) -> Edit | None:
    import yaml

    try:
        tree = yaml.load(b, Loader=getattr(yaml, "CSafeLoader", None) or yaml.SafeLoader)
    except (yaml.YAMLError, ValueError, RecursionError):
        return None
    r = rng.random()
    if r < 0.75:
        t, how, name = mutate_tree(tree, rng)
        try:
            return _yaml_dump(t).encode(), how, name
        except (yaml.YAMLError, RecursionError):
            return None
    if r < 0.85:
        deep = "[" * 5000 + "]" * 5000
        return (b.decode(errors="replace") + f"\ndeep_fuzz_key: {deep}\n").encode(), "deep nesting", None
    text, how = _splice_text(b.decode(errors="replace"), rng, _TEXT_TOKENS + _YAML_EXTRA)
    return text.encode(), how, None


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


def _lying_header(shape: tuple, dtype: str = "<f4", data: bytes = b"\x00" * 64) -> bytes:
    """A .npy payload whose header declares ``shape`` but which holds only ``data``."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    f = io.BytesIO()
    np.lib.format.write_array_header_1_0(f, header)
    return f.getvalue() + data


@functools.lru_cache(maxsize=32)
def _bomb_archive(mib: int, name: str) -> bytes:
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
        out[key] = _lying_header(big, a.dtype.str if a.dtype.kind in "fiu" else "<f4")
        how = f"header declares shape {big} over 64 bytes"
    elif r < 0.80:
        out[key] = _lying_header((3,), "|O", pickle.dumps(np.array([1, 2, 3], dtype=object), protocol=2))
        how = "a pickled object payload"
    elif r < 0.84:
        out[key] = _lying_header((2, 2), "<f4", b"\x00" * 4)
        how = "payload shorter than the header's shape"
    elif r < 0.88:
        mib = int(rng.choice([80, 160]))
        buf = io.BytesIO(_bomb_archive(mib, key + ".npy"))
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
        return _lying_header(big), f"header declares {big}", None
    if r < 0.8:
        return _lying_header((4,), "|O", b"cos\nsystem\n(S'true'\ntR."), "forbidden pickle payload", None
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
        d["kintree_table" if base else "x"] = _shared_bomb(int(rng.choice([30, 45])))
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
    ".json": (_json_mutator,),
    ".yaml": (_yaml_mutator,),
    ".yml": (_yaml_mutator,),
    ".pkl": (_pickle_mutator,),
    ".pickle": (_pickle_mutator,),
    ".safetensors": (_safetensors_mutator,),
}


# ============================================================================ generation
def file_seeds(paths: Iterable[str | Path], name: str | None = None) -> Callable[[], list[Sample]]:
    """Seeds from existing files: one single-file sample each (named ``name`` or the file's name)."""
    paths = [Path(p) for p in paths]

    def seeds() -> list[Sample]:
        return [
            Sample({name or p.name: p.read_bytes()}, entry=name or p.name, how=f"seed {p.name}")
            for p in paths
        ]

    return seeds


def _mutate(sample: Sample, target: Target, rng: Rng) -> Sample:
    names = sorted(sample.files)
    # Prefer the entry file; directories: any member.
    name = sample.entry if sample.entry and rng.random() < 0.9 else names[int(rng.integers(len(names)))]
    data = sample.files[name]
    suffix = Path(name).suffix.lower()
    structured = tuple(FORMAT_MUTATORS.get(suffix, ())) + tuple(target.mutators.get(suffix, ()))
    if len(names) > 1 and not sample.entry and rng.random() < 0.03:
        files = dict(sample.files)
        del files[name]
        how = f"{sample.how} | delete {name}"
        return dataclasses.replace(sample, files=files, how=how, field=None, edits=sample.edits + 1)
    edit = None
    if structured and rng.random() < 0.6:
        m = structured[int(rng.integers(len(structured)))]
        try:
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                edit = m(data, rng)
        except Exception:  # an earlier edit broke the structure this mutator expects
            edit = None
    if edit is None:
        m = BYTE_MUTATORS[int(rng.integers(len(BYTE_MUTATORS)))]
        edit = m(data, rng)
    if edit is None:
        edit = _insert(data, rng)
    new, how, fld = edit
    files = dict(sample.files)
    files[name] = new
    return Sample(
        files,
        sample.entry,
        f"{sample.how} | {name}: {how}",
        fld if not sample.edits else None,
        sample.edits + 1,
    )


def generate(target: Target, n: int, seed: int = 0) -> Iterable[Sample]:
    """``n`` inputs for ``target``: its seeds first, then seeded mutations (1–3 stacked edits)."""
    seeds = list(target.seeds())
    if not seeds:
        raise ValueError(f"fuzz target {target.name!r} has no seeds")
    rng = np.random.default_rng([seed, zlib.crc32(target.name.encode())])
    for i in range(n):
        s = seeds[i % len(seeds)]
        if i < len(seeds):
            yield s
            continue
        s = dataclasses.replace(s, how=f"[{s.how}]")
        for _ in range(1 + int(rng.choice([0, 0, 0, 0, 0, 0, 0, 1, 1, 2]))):
            s = _mutate(s, target, rng)
        yield s


# ============================================================================ checks
def check_message(message: str, path: Path, fld: str | None) -> str | None:
    """Why a refusal's message is unacceptable, or None: it must name the file (and ``fld``)."""
    low = message.lower()
    for phrase in BANNED_PHRASES:
        if phrase in low:
            return f"message advises unsafe loading ({phrase!r})"
    if len(message) > MAX_MESSAGE:
        return f"message is {len(message)} characters long"
    if str(path) not in message and path.name not in message:
        return "message does not name the file"
    if fld is not None and fld not in message:
        return f"message does not name the field {fld!r}"
    return None


def finite_tree(obj: Any, *, limit: int = 1_000_000) -> None:
    """Raise ValueError if ``obj`` (dataclasses, mappings, sequences, arrays, tensors) holds a
    non-finite number; shared references are visited once, at most ``limit`` nodes."""
    stack, seen, n = [obj], set(), 0
    while stack:
        x = stack.pop()
        n += 1
        if n > limit:
            raise ValueError(f"more than {limit} values (an expanded alias bomb?)")
        if id(x) in seen and not isinstance(x, int | float):
            continue
        seen.add(id(x))
        if isinstance(x, bool) or x is None or isinstance(x, str | bytes):
            continue
        if isinstance(x, float | np.floating):
            if not math.isfinite(float(x)):
                raise ValueError(f"non-finite value {x}")
        elif isinstance(x, np.ndarray):
            if x.dtype.kind in "fc" and not np.isfinite(x).all():
                raise ValueError("non-finite array")
            if x.dtype.kind == "O":
                raise ValueError("object array")
        elif hasattr(x, "detach") and hasattr(x, "isfinite"):
            if not bool(x.isfinite().all()):
                raise ValueError("non-finite tensor")
        elif dataclasses.is_dataclass(x) and not isinstance(x, type):
            stack.extend(getattr(x, f.name) for f in dataclasses.fields(x))
        elif isinstance(x, dict):
            stack.extend(x.keys())
            stack.extend(x.values())
        elif isinstance(x, list | tuple | set | frozenset):
            stack.extend(x)


# ============================================================================ the runner
class _Invalid(Exception):
    """The validator rejected what the loader returned."""


class FuzzTimeout(BaseException):
    """Raised in the main thread when an input exceeds its time budget."""


def _rss_kib(field_name: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field_name + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class _MemoryGuard:
    """A thread that stops an input whose resident memory grows past a hard limit (SIGALRM to the
    main thread), so that one runaway input cannot take the machine down before it is measured."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._limit_kib: int | None = None
        self.tripped = False
        self._thread = threading.Thread(target=self._run, daemon=True, name="fuzz-memory-guard")
        self._thread.start()

    def arm(self, limit_bytes: float) -> None:
        rss = _rss_kib("VmRSS")
        with self._lock:
            self.tripped = False
            self._limit_kib = None if rss is None else rss + int(limit_bytes // 1024)

    def disarm(self) -> None:
        with self._lock:
            self._limit_kib = None

    def _run(self) -> None:
        while True:
            time.sleep(0.02)
            with self._lock:
                if self._limit_kib is None:
                    continue
                rss = _rss_kib("VmRSS")
                if rss is not None and rss > self._limit_kib:
                    self.tripped, self._limit_kib = True, None
                    signal.pthread_kill(threading.main_thread().ident, signal.SIGALRM)


_GUARD: _MemoryGuard | None = None


@contextlib.contextmanager
def _alarm(seconds: float, memory_limit: float):
    """SIGALRM → FuzzTimeout after ``seconds`` or when the resident set grows by ``memory_limit``
    bytes (main thread on POSIX; elsewhere the input is only timed and measured)."""
    global _GUARD
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable:
        yield None
        return

    def handler(signum, frame):
        raise FuzzTimeout(f"over {seconds} s")

    old = signal.signal(signal.SIGALRM, handler)
    if _GUARD is None:
        _GUARD = _MemoryGuard()
    _GUARD.arm(memory_limit)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield _GUARD
    finally:
        _GUARD.disarm()
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _peak(tracing: bool, base: int, rss0: int | None) -> int:
    """Bytes allocated at the peak since the input started: tracemalloc's and the resident set's."""
    peak = tracemalloc.get_traced_memory()[1] - base if tracing else 0
    if rss0 is not None:
        hwm = _rss_kib("VmHWM")
        if hwm is not None:
            peak = max(peak, (hwm - rss0) * 1024)
    return int(peak)


def _write(sample: Sample, root: Path) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for rel, data in sample.files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return root / sample.entry if sample.entry else root


def run_one(
    target: Target,
    sample: Sample,
    workdir: Path,
    *,
    budget_s: float | None = None,
    alloc_floor: int = 64 << 20,
    alloc_factor: float = 50.0,
) -> Outcome:
    """Load one input and classify it (module docstring). ``tracemalloc`` must be tracing."""
    budget = target.budget_s if budget_s is None else budget_s
    root = Path(tempfile.mkdtemp(prefix=f"{target.name}-", dir=workdir))
    path = _write(sample, root)
    out = Outcome("ok", sample.how, sample.size)
    rss0 = _rss_kib("VmRSS") if _reset_hwm() else None
    tracing, base = tracemalloc.is_tracing(), 0
    if tracing:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
    result = None
    peak_at_load: int | None = None
    limit = max(alloc_floor, alloc_factor * sample.size)
    guard = None
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            try:
                with _alarm(budget, max(4 * limit, 1 << 30)) as guard:
                    try:
                        result = target.load(path)
                    finally:  # the loader's cost only, not the validator's
                        peak_at_load = _peak(tracing, base, rss0)
                        out.seconds = time.perf_counter() - t0
                    if target.validate is not None:
                        try:
                            target.validate(result)
                        except Exception as exc:
                            raise _Invalid(f"{type(exc).__name__}: {exc}") from exc
            except _Invalid as exc:
                out.kind, out.error, out.message = "failure", "invalid result", str(exc)[:4000]
                out.problem = "the loader returned data the validator rejects"
            except FuzzTimeout:
                if guard is not None and guard.tripped:
                    out.kind, out.problem = (
                        "failure",
                        f"stopped: resident memory grew past {4 * limit:.3g} bytes",
                    )
                else:
                    out.kind, out.problem = "failure", f"timeout (over {budget} s)"
            except GshoiError as exc:
                out.kind, out.error, out.message = "refused", type(exc).__name__, str(exc)[:4000]
                why = check_message(str(exc), path, sample.field)
                if why:
                    out.kind, out.problem = "failure", why
            except (Exception, RecursionError, MemoryError) as exc:
                out.kind, out.error = "failure", type(exc).__name__
                out.message = str(exc)[:4000]
                out.problem = "not a GshoiError"
            numpy_warnings = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    finally:
        if peak_at_load is None:  # stopped before the loader returned (timeout, memory guard)
            peak_at_load = _peak(tracing, base, rss0)
            out.seconds = time.perf_counter() - t0
        out.peak_bytes = peak_at_load
        del result
        shutil.rmtree(root, ignore_errors=True)
    if out.kind != "failure":
        if out.peak_bytes > limit:
            out.kind, out.problem = (
                "failure",
                f"allocated {out.peak_bytes >> 20} MiB (limit {int(limit) >> 20} MiB)",
            )
        elif out.seconds > budget:
            out.kind, out.problem = "failure", f"took {out.seconds:.2f} s (budget {budget} s)"
        elif numpy_warnings:
            w = numpy_warnings[0]
            out.kind, out.problem = (
                "failure",
                f"RuntimeWarning: {w.message} ({Path(w.filename).name}:{w.lineno})",
            )
    return out


def run_target(
    target: Target,
    n: int,
    seed: int = 0,
    *,
    workdir: str | Path | None = None,
    keep: int = 20,
    **limits: Any,
) -> dict:
    """Generate ``n`` inputs for ``target``, run each (:func:`run_one`): the per-loader counts.

    Returns ``{"inputs", "ok", "refused", "failures", "worst_peak_alloc_ratio", "peak_alloc_bytes",
    "slowest_s", "seconds", "failed": [first ``keep`` failures], ...}``; the ratio is the peak
    allocation over the input's bytes, counting inputs smaller than :data:`RATIO_MIN_BYTES` as that
    size (fixed per-call costs would dominate tiny files). Seeds that do not load ``ok`` are
    failures too. Runs the seeds once untimed first (warm-up: imports, caches).
    """
    started = not tracemalloc.is_tracing()
    if started:
        tracemalloc.start()
    own = workdir is None
    wd = Path(tempfile.mkdtemp(prefix="gshoi-fuzz-")) if own else Path(workdir)
    counts = {"ok": 0, "refused": 0, "failure": 0}
    failed: list[dict] = []
    worst, peak_max, slowest = 0.0, 0, 0.0
    worst_how = slowest_how = ""
    t0 = time.perf_counter()
    try:
        for s in target.seeds():  # warm-up
            with contextlib.suppress(Exception):
                _write(s, wd / "warm")
                target.load(wd / "warm" / s.entry if s.entry else wd / "warm")
            shutil.rmtree(wd / "warm", ignore_errors=True)
        n_seeds = len(target.seeds())
        for i, s in enumerate(generate(target, n, seed)):
            o = run_one(target, s, wd, **limits)
            if i < n_seeds and o.kind != "ok":
                o.kind, o.problem = "failure", f"seed did not load: {o.problem or o.message}"
            counts[o.kind] += 1
            ratio = o.peak_bytes / max(o.size, RATIO_MIN_BYTES)
            if ratio > worst:
                worst, worst_how = ratio, f"{o.how} ({o.size} bytes, peak {o.peak_bytes} bytes)"
            peak_max = max(peak_max, o.peak_bytes)
            if o.seconds > slowest:
                slowest, slowest_how = o.seconds, o.how
            if o.kind == "failure" and len(failed) < keep:
                failed.append(o.to_dict())
    finally:
        if started:
            tracemalloc.stop()
        if own:
            shutil.rmtree(wd, ignore_errors=True)
    return {
        "inputs": sum(counts.values()),
        "ok": counts["ok"],
        "refused": counts["refused"],
        "failures": counts["failure"],
        "worst_peak_alloc_ratio": round(worst, 2),
        "peak_alloc_bytes": peak_max,
        "slowest_s": round(slowest, 4),
        "seconds": round(time.perf_counter() - t0, 2),
        "worst_alloc_input": worst_how,
        "slowest_input": slowest_how,
        "failed": failed,
    }


def summarize(stats: dict) -> str:
    """A readable list of a run's failures (for assertion messages)."""
    lines = [
        f"{stats['failures']} of {stats['inputs']} inputs failed "
        f"(ok {stats['ok']}, refused {stats['refused']}):"
    ]
    for f in stats["failed"]:
        lines.append(f"- {f['how']}\n    {f['problem']}: {f['error']}: {f['message'][:300]}")
    return "\n".join(lines)


def environ_int(name: str, default: int) -> int:
    """An integer from the environment (for CI knobs such as the number of inputs)."""
    v = os.environ.get(name)
    return default if v is None or not v.strip() else int(v)


def assert_clean(target: Target, n: int, seed: int = 0, **kw: Any) -> dict:
    """Run ``n`` inputs (``GSHOI_FUZZ_INPUTS`` overrides ``n``) and raise AssertionError listing the
    failures, if any; also require both outcomes to occur (a fuzzer that only ever produces
    refusals, or only valid files, tests little). Returns the counts."""
    stats = run_target(target, environ_int("GSHOI_FUZZ_INPUTS", n), seed, **kw)
    if stats["failures"]:
        raise AssertionError(f"{target.name}: {summarize(stats)}")
    if not (stats["ok"] and stats["refused"]):
        raise AssertionError(f"{target.name}: expected both valid and refused inputs, got {stats}")
    return stats
