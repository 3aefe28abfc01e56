"""Load MANO model pickles without running arbitrary code and without chumpy.

A pickle can call any importable function while it loads, so ``pickle.load`` on a file
from the internet is remote code execution. MANO's files are Python 2 pickles that hold
numpy arrays, a scipy sparse matrix and ``chumpy.ch.Ch`` objects (chumpy is unmaintained
and does not install on current Python). :func:`safe_load_pickle` therefore uses an
unpickler whose ``find_class`` knows a short allow-list:

* numpy array, dtype and scalar reconstruction (old ``numpy.core`` and new ``numpy._core``
  module paths);
* scipy.sparse csc/csr/coo matrices and arrays under their old (``scipy.sparse.csc``) and
  new (``scipy.sparse._csc``) module paths, mapped to the public scipy.sparse classes;
* ``copyreg._reconstructor`` (``copy_reg`` in Python 2), ``object``, ``set``,
  ``frozenset`` and ``_codecs.encode`` restricted to latin-1 (how protocol 2 stores bytes);
* chumpy classes, mapped to inert local stand-ins that only record their pickled state.

Anything else raises :class:`UnsafePickleError`. After loading, every ``chumpy.ch.Ch``
stand-in is replaced by the numpy array it holds (its state's ``'x'``). Other chumpy
classes (lazy expressions such as ``chumpy.reordering.transpose``) cannot be evaluated
without chumpy; they stay :class:`ChumpyStandIn` objects for the caller to reject.
"""

from __future__ import annotations

import codecs
import copyreg
import functools
import io
import logging
import math
import os
import pickle
from typing import IO, Any

import numpy as np

from gshoi.errors import FileFormatError, GshoiError, MissingFileError, UnsafePickleError

log = logging.getLogger(__name__)

__all__ = ["ChumpyStandIn", "safe_load_pickle", "safe_loads_pickle", "to_array"]


class ChumpyStandIn:
    """Inert replacement for a chumpy class: remembers the class name and pickled state."""

    chumpy_class: str = "chumpy.ch.Ch"

    def __new__(cls, *args: Any, **kwargs: Any) -> ChumpyStandIn:
        # NEWOBJ / copyreg._reconstructor create the object without calling __init__.
        return super().__new__(cls)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.state: Any = None

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __repr__(self) -> str:
        keys = sorted(self.state) if isinstance(self.state, dict) else type(self.state).__name__
        return f"<stand-in for {self.chumpy_class}, state {keys}>"


_stand_ins: dict[str, type[ChumpyStandIn]] = {"chumpy.ch.Ch": ChumpyStandIn}


def _stand_in(qualified: str) -> type[ChumpyStandIn]:
    if qualified not in _stand_ins:
        _stand_ins[qualified] = type(
            "ChumpyStandIn_" + qualified.replace(".", "_"),
            (ChumpyStandIn,),
            {"chumpy_class": qualified},
        )
    return _stand_ins[qualified]


def _latin1_encode(obj: str, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it (bytes as latin-1 text), nothing more."""
    if codecs.lookup(encoding).name != "iso8859-1" or not isinstance(obj, str):
        raise pickle.UnpicklingError(f"_codecs.encode is only allowed with latin-1, got {encoding!r}")
    return codecs.encode(obj, "latin1", errors)


def _bytes(*args: Any) -> bytes:
    """``bytes`` as protocol-2 pickles use it (``bytes()`` for b"", e.g. an empty numpy array's
    data), or from a list of ints; never ``bytes(n)``, which would allocate n bytes."""
    if not args:
        return b""
    if len(args) == 1 and isinstance(args[0], list | tuple):
        return bytes(args[0])
    raise pickle.UnpicklingError("bytes() is only allowed without arguments or from a list of ints")


def _numpy_globals() -> dict[tuple[str, str], Any]:
    try:  # numpy >= 2
        from numpy._core import multiarray
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import multiarray  # type: ignore[no-redef]
    out: dict[tuple[str, str], Any] = {}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        out[(mod, "_reconstruct")] = multiarray._reconstruct
        out[(mod, "scalar")] = multiarray.scalar
    out[("numpy", "ndarray")] = np.ndarray
    out[("numpy", "dtype")] = np.dtype
    return out


_SPARSE_KINDS = ("csc", "csr", "coo")
_SPARSE_MODULES = frozenset(
    ["scipy.sparse"]
    + [f"scipy.sparse.{p}{k}" for k in _SPARSE_KINDS for p in ("", "_")]
    + ["scipy.sparse.compressed", "scipy.sparse._compressed", "scipy.sparse.base"]
    + ["scipy.sparse._base", "scipy.sparse._arrays"]
)
_SPARSE_NAMES = frozenset(f"{k}_{t}" for k in _SPARSE_KINDS for t in ("matrix", "array"))
_BUILTINS = {"object": object, "set": set, "frozenset": frozenset}
_CHUMPY_OPTIONAL_MODULES = ("chumpy.reordering", "chumpy.ch_ops")


class _RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that resolves only the allow-listed globals (see the module docstring)."""

    def __init__(self, file: IO[bytes], source: str) -> None:
        super().__init__(file, encoding="latin1")
        self._source = source
        self._numpy = _numpy_globals()

    def find_class(self, module: str, name: str) -> Any:
        resolved = self._resolve(module, name)
        if resolved is None:
            raise UnsafePickleError(
                f"refused to load {module}.{name} from {self._source}: the MANO loader only "
                "allows numpy arrays, scipy.sparse matrices and chumpy arrays. If this file "
                "really is a MANO model, re-save it with plain numpy arrays."
            )
        return resolved

    def _resolve(self, module: str, name: str) -> Any:
        if (module, name) in self._numpy:
            return self._numpy[(module, name)]
        if module in ("copyreg", "copy_reg") and name == "_reconstructor":
            return copyreg._reconstructor
        if module in ("builtins", "__builtin__") and name in _BUILTINS:
            return _BUILTINS[name]
        if module in ("builtins", "__builtin__") and name == "bytes":
            return _bytes
        if module == "_codecs" and name == "encode":
            return _latin1_encode
        if module in _SPARSE_MODULES and name in _SPARSE_NAMES:
            import scipy.sparse

            return getattr(scipy.sparse, name)
        if module == "chumpy.ch" and name == "Ch":
            return ChumpyStandIn
        if module in _CHUMPY_OPTIONAL_MODULES and name.isidentifier():
            return _stand_in(f"{module}.{name}")
        return None

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"refused persistent id {pid!r} in {self._source}")


def _state_dict(state: Any) -> dict | None:
    """The attribute dict of a pickled state: a dict, or (dict, slots) for slotted classes."""
    if isinstance(state, dict):
        return state
    if isinstance(state, tuple) and len(state) == 2:
        merged: dict = {}
        for part in state:
            if isinstance(part, dict):
                merged.update(part)
        return merged
    return None


#: Deepest nesting of containers a loaded pickle may have (MANO files nest 3 levels).
MAX_DEPTH = 100


def _check_graph(obj: Any, source: str, nbytes: int) -> None:
    """Refuse object graphs nested deeper than :data:`MAX_DEPTH`, holding a cycle, or whose shared
    references expand them beyond ``2 · nbytes + 10,000`` items (a pickle bomb: every pickled item
    costs at least one byte, so only references to the same container repeated over and over get
    past this). See :func:`gshoi.config.check_object_graph`."""
    from gshoi.config import check_object_graph

    check_object_graph(obj, source, max_items=2 * nbytes + 10_000, max_depth=MAX_DEPTH, what="pickle",
                       children=_children)  # fmt: skip


def _children(x: Any) -> list[tuple[Any, Any]] | None:
    """(label, item) pairs of a container (:func:`gshoi.config.check_object_graph`); a stand-in: its state."""
    from gshoi.config import _items

    if isinstance(x, ChumpyStandIn):
        return [("<chumpy state>", x.state)]
    return _items(x)


def _convert(obj: Any, source: str, where: str) -> Any:
    """Replace chumpy ``Ch`` stand-ins by numpy arrays, recursively through containers."""
    if type(obj) is ChumpyStandIn:
        state = _state_dict(obj.state)
        if state is None or "x" not in state:
            found = sorted(state) if state is not None else type(obj.state).__name__
            raise FileFormatError(
                f"{source}: the chumpy array at {where} has no data (its pickled state has no "
                f"'x'; found {found}); re-save the model with plain numpy arrays"
            )
        return np.asarray(_convert(state["x"], source, where))
    if isinstance(obj, dict):
        return {k: _convert(v, source, f"{where}[{k!r}]") for k, v in obj.items()}
    if isinstance(obj, list):
        return [_convert(v, source, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, tuple):
        return tuple(_convert(v, source, f"{where}[{i}]") for i, v in enumerate(obj))
    return obj


def _checked(m: Any) -> Any:
    """``m`` after checking what scipy's dense conversion trusts: it does not bounds-check indices,
    so a corrupt index array would write outside the dense array (a crash, or worse)."""
    if m.data.dtype.kind not in "biuf":
        raise ValueError(f"data of dtype {m.data.dtype}")
    if m.format in ("csr", "csc"):
        m.check_format(full_check=True)  # index bounds, indptr monotonic and consistent lengths
    elif m.format == "coo":
        rows, cols = m.row, m.col
        if not (len(rows) == len(cols) == len(m.data)):
            raise ValueError("row, col and data lengths differ")
        if len(rows) and not (
            0 <= rows.min() and rows.max() < m.shape[0] and 0 <= cols.min() and cols.max() < m.shape[1]
        ):
            raise ValueError("indices outside the shape")
    else:
        raise ValueError(f"unsupported sparse format {m.format!r}")
    return m


def _sparse_to_dense(value: Any, what: str, source: str) -> np.ndarray:
    import scipy.sparse

    try:
        checked = _checked(value)
    except AttributeError:  # an old scipy's attribute layout: rebuild from the raw arrays below
        checked = None
    except Exception as exc:
        raise FileFormatError(f"{source}: {what} is a broken sparse matrix ({str(exc)[:200]})") from exc
    try:
        if checked is None:
            d = value.__dict__
            fmt = type(value).__name__[:3]
            shape = d.get("_shape") or d.get("shape")
            if fmt == "coo":
                coords = d.get("coords") or (d["row"], d["col"])
                checked = _checked(scipy.sparse.coo_matrix((d["data"], tuple(coords)), shape=shape))
            else:
                args = (d["data"], d["indices"], d["indptr"])
                checked = _checked(getattr(scipy.sparse, f"{fmt}_matrix")(args, shape=shape))
        return np.asarray(checked.toarray())
    except Exception as exc:
        raise FileFormatError(f"{source}: {what} is a broken sparse matrix ({str(exc)[:200]})") from exc


#: Most elements :func:`to_array` densifies from a sparse matrix when no shape is expected.
MAX_DENSE = 10_000_000


def to_array(value: Any, what: str, source: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """A loaded value as a dense numeric numpy array (sparse matrices densified).

    ``what`` and ``source`` name the value and its file in the FileFormatError raised for
    anything that is not an array (e.g. a chumpy expression that needs chumpy). A sparse
    matrix is densified only if it has the expected ``shape`` (when given) and at most
    :data:`MAX_DENSE` elements: its declared shape costs nothing to store.
    """
    import scipy.sparse

    if isinstance(value, ChumpyStandIn):
        raise FileFormatError(
            f"{source}: {what} is a chumpy expression ({value.chumpy_class}) that cannot be "
            "evaluated without chumpy; re-save the model with plain numpy arrays"
        )
    if scipy.sparse.issparse(value):
        try:
            declared = tuple(int(n) for n in value.shape)
        except Exception as exc:
            raise FileFormatError(f"{source}: {what} is a broken sparse matrix ({exc})") from exc
        if (shape is not None and declared != tuple(shape)) or math.prod(declared) > MAX_DENSE:
            raise FileFormatError(
                f"{source}: {what} is a sparse matrix of shape {declared}, expected "
                f"{tuple(shape) if shape is not None else f'at most {MAX_DENSE} elements'}"
            )
        return _sparse_to_dense(value, what, source)
    try:
        arr = np.asarray(value)
    except Exception as exc:
        raise FileFormatError(f"{source}: {what} is not an array ({type(value).__name__})") from exc
    if arr.dtype.kind not in "biuf":
        raise FileFormatError(f"{source}: {what} is not a numeric array ({type(value).__name__})")
    return arr


def _open(path_or_file: str | os.PathLike | IO[bytes]) -> tuple[IO[bytes], str, bool]:
    if isinstance(path_or_file, str | os.PathLike):
        path = os.fspath(path_or_file)
        if not os.path.exists(path):
            raise MissingFileError(f"pickle file not found: {path}")
        if os.path.isdir(path):
            raise FileFormatError(f"{path} is a directory, expected a pickle file")
        try:
            return open(path, "rb"), path, True
        except OSError as exc:
            raise GshoiError(f"cannot read {path}: {exc}") from exc
    source = str(getattr(path_or_file, "name", "<stream>"))
    return path_or_file, source, False


def safe_load_pickle(path_or_file: str | os.PathLike | IO[bytes]) -> object:
    """Load a (Python 2 or 3) pickle through the allow-list unpickler.

    path_or_file: a path or a binary file object. Returns the loaded object with chumpy
    arrays replaced by numpy arrays.

    Raises:
        MissingFileError: the path does not exist.
        UnsafePickleError: the pickle references something outside the allow-list.
        FileFormatError: the data is truncated or not a pickle.
    """
    f, source, owned = _open(path_or_file)
    try:
        data = f.read()
    finally:
        if owned:
            f.close()
    if not data:
        raise FileFormatError(f"{source} is truncated or empty (not a complete pickle)")
    _prescan(data, source)
    try:
        obj = _RestrictedUnpickler(io.BytesIO(data), source).load()
    except GshoiError:
        raise
    except EOFError as exc:
        raise FileFormatError(f"{source} is truncated or empty (not a complete pickle)") from exc
    except Exception as exc:  # garbage data raises many types: all mean "not a pickle"
        text = str(exc)[:200]
        raise FileFormatError(f"{source} is not a valid pickle ({type(exc).__name__}: {text})") from exc
    log.debug("loaded pickle %s (%s)", source, type(obj).__name__)
    _check_graph(obj, source, len(data))
    return _convert(obj, source, "top level")


def _prescan(data: bytes, source: str) -> None:
    """Walk the opcodes without running them: every length an opcode declares must fit in the data.

    The C unpickler allocates a counted string or bytes object at its declared length before
    reading it, so a corrupt length field would cost up to 4 GiB (or 2^63 bytes) first. Only
    the arguments' lengths are parsed (nothing is decoded): a few microseconds per opcode.
    """
    table = _opcode_table()
    i, n = 0, len(data)
    while i < n:
        spec = table.get(data[i])
        if spec is None:
            raise FileFormatError(f"{source} is not a valid pickle (unknown opcode {data[i]:#x} at byte {i})")
        code, size = spec
        i += 1
        if size >= 0:
            i += size
        elif size in (-1, -6):  # up to a newline (two for a GLOBAL's module and name)
            for _ in range(1 if size == -1 else 2):
                j = data.find(b"\n", i)
                i = n + 1 if j < 0 else j + 1
        else:  # a counted argument: 1-, 4- or 8-byte little-endian length, then that many bytes
            width = {-2: 1, -3: 4, -4: 4, -5: 8}[size]
            if i + width > n:
                break
            length = int.from_bytes(data[i : i + width], "little", signed=size == -3)
            if length < 0:
                raise FileFormatError(f"{source} is not a valid pickle (negative length at byte {i})")
            i += width + length
        if i > n:
            break
        if code == ".":  # STOP
            return
    raise FileFormatError(
        f"{source} is truncated or not a valid pickle (an opcode's argument runs past the end of the data)"
    )


@functools.lru_cache(maxsize=1)
def _opcode_table() -> dict[int, tuple[str, int]]:
    """Opcode byte → (code, argument size: ≥ 0 fixed, -1 up to a newline, -6 two lines, -2/-3/-4/-5
    counted by a 1-byte / signed 4-byte / unsigned 4-byte / 8-byte length), from :mod:`pickletools`."""
    import pickletools

    out = {}
    for op in pickletools.opcodes:
        arg = op.arg
        size = 0 if arg is None else arg.n
        if arg is not None and arg.name == "stringnl_noescape_pair":
            size = -6  # GLOBAL, INST: "module\nname\n"
        out[ord(op.code)] = (op.code, size)
    return out


def safe_loads_pickle(data: bytes, source: str = "<bytes>") -> object:
    """:func:`safe_load_pickle` for in-memory data; ``source`` names it in errors."""
    buf = io.BytesIO(data)
    buf.name = source  # type: ignore[attr-defined]
    return safe_load_pickle(buf)
