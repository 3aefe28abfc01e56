"""Small file helpers shared by gshoi's formats (no pickle anywhere), and the one atomic writer.

Every file gshoi writes (manifests, meta.json, pose tracks, PLYs, meshes, caches, checkpoints,
JSON reports) goes through :func:`atomic_path` (or :func:`atomic_write` on top of it): the bytes
go to a temporary file in the same directory, which is flushed and fsynced and then moved over
the target with :func:`os.replace`, so a reader sees either the old file or the complete new
one, never a partial file, whenever the writer is killed. A killed writer leaves its temporary
file behind: its name is ``.<stem>.gshoi-tmp-<pid>-<random><suffix>`` (hidden, with the target's
suffix so that writers which pick a format from the suffix still work); readers open files by
their real names and never see it, and :func:`remove_stale_temps` deletes those of dead writers.
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

from gshoi.errors import FileFormatError, GshoiError, MissingFileError

#: Marks gshoi's temporary files: ``.<stem>.gshoi-tmp-<pid>-<random><suffix>``.
TEMP_TAG = ".gshoi-tmp-"


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.stem}{TEMP_TAG}{os.getpid()}-{secrets.token_hex(4)}{path.suffix}")


def _fsync(path: Path, directory: bool = False) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    except OSError:
        if directory:  # some platforms cannot open directories: the rename is then as durable as it gets
            return
        raise
    try:
        os.fsync(fd)
    except OSError:
        if not directory:
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` for a writer that wants a file name (np.savez to a handle,
    safetensors' save_file, trimesh's export, PIL's save); on a clean exit it is fsynced and moved
    over ``path``, on an exception it is deleted and ``path`` is left as it was.

    The parent directory is created. The temporary name keeps ``path``'s suffix.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"atomic_path: the writer for {path} wrote nothing to {tmp}")
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync(path.parent, directory=True)


def atomic_write(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` (a str is UTF-8 encoded) to ``path`` atomically (:func:`atomic_path`); returns path."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data.encode("utf-8") if isinstance(data, str) else data)
    return path


def is_temp(path: str | Path) -> bool:
    """Whether ``path`` is one of gshoi's temporary files (:func:`atomic_path`)."""
    name = Path(path).name
    return name.startswith(".") and TEMP_TAG in name


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists (another user's) or unknown: keep its file
    return True


def remove_stale_temps(directory: str | Path, *, recursive: bool = True) -> int:
    """Delete the temporary files of killed writers under ``directory``; returns how many.

    A temporary file whose writer process (the pid in its name) is still alive is kept, so a
    concurrent writer (another rank, a build worker) is never disturbed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return 0
    n = 0
    for p in directory.rglob(f"*{TEMP_TAG}*") if recursive else directory.glob(f"*{TEMP_TAG}*"):
        if not (p.is_file() and is_temp(p)):
            continue
        try:
            pid = int(p.name.split(TEMP_TAG, 1)[1].split("-", 1)[0])
        except ValueError:
            pid = -1
        if pid > 0 and _pid_alive(pid):
            continue
        with contextlib.suppress(OSError):
            p.unlink()
            n += 1
    return n


def _safe_text(exc: BaseException) -> str:
    """An exception's text for a user-facing message, minus numpy's advice to unpickle untrusted data."""
    text = f"{type(exc).__name__}: {exc}"
    if any(w in text.lower() for w in ("pickle", "unsafe", "trust")):
        return "it holds pickled (object) data, which gshoi never loads"
    return text[:300]


_CHUNK = 1 << 20


def read_npy(f: IO[bytes], nbytes: int, where: str, *, objects: Callable[[bytes, str], Any] | None = None):
    """The array of one ``.npy`` payload of ``nbytes`` bytes read from ``f``, without pickle.

    The header is checked against the payload's size before anything is allocated: a header
    that declares more data than the payload holds is refused. ``where`` names the file and
    field in errors. Object (pickled) arrays are refused unless ``objects`` decodes them:
    ``objects(pickle bytes, where)`` (e.g. the restricted unpickler).
    """
    fmt = np.lib.format
    try:
        version = fmt.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(f)
        else:
            raise FileFormatError(f"{where}: unsupported .npy format version {version}")
        have = nbytes - f.tell()
    except GshoiError:
        raise
    except Exception as exc:  # bad magic, a malformed header dict: ValueError, EOFError, SyntaxError
        raise FileFormatError(f"{where}: not a .npy array ({_safe_text(exc)})") from exc
    if dtype.hasobject:
        if objects is None:
            raise FileFormatError(
                f"{where}: holds Python objects (a pickled array), which gshoi never loads from .npz "
                "files; re-save it as a numeric or text array"
            )
        return objects(f.read(max(have, 0)), where)
    count = math.prod(shape)
    need = count * dtype.itemsize
    if (dtype.itemsize == 0 and count) or need != have:
        raise FileFormatError(
            f"{where}: the header declares shape {shape} of {dtype} ({need} bytes) but {max(have, 0)} bytes "
            "follow (truncated or corrupt)"
        )
    arr = np.empty(count, dtype=dtype)
    buf = memoryview(arr.view(np.uint8)) if need else memoryview(b"")
    got = 0
    while got < need:
        n = f.readinto(buf[got : got + _CHUNK])
        if not n:
            raise FileFormatError(f"{where}: truncated array data ({got} of {need} bytes)")
        got += n
    return arr.reshape(shape, order="F" if fortran else "C")


def _npz_budget(size: int) -> int:
    from gshoi.limits import cap

    return int(max(cap("npz_min_bytes"), cap("npz_max_ratio") * size))


def load_npz(
    path: str | Path, what: str, *, objects: Callable[[bytes, str], Any] | None = None
) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, read without pickle.

    ``what`` names the format in errors ("pose track", "pose PCA", ...): a missing file is a
    :class:`MissingFileError`, anything unreadable a :class:`FileFormatError` naming the file
    and the member. Members are refused before they are read when their headers declare more
    data than they hold, or when they would inflate beyond ``max(npz_min_bytes, npz_max_ratio
    × the archive's size)`` (:mod:`gshoi.limits`; a zip bomb). Object arrays are refused
    unless ``objects`` decodes them (see :func:`read_npy`).
    """
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"{what} {path} does not exist")
    if not path.is_file():
        raise FileFormatError(f"{what} {path} is not a file")
    try:
        with zipfile.ZipFile(path) as z:
            infos = [i for i in z.infolist() if not i.is_dir()]
            budget, total = _npz_budget(path.stat().st_size), 0
            for info in infos:
                total += info.file_size
                if total > budget:
                    raise FileFormatError(
                        f"{path}: {what} member {info.filename!r} inflates to {info.file_size} bytes, "
                        f"beyond the limit of {budget} bytes for a {path.stat().st_size}-byte archive "
                        "(a zip bomb?); "
                        "raise GSHOI_NPZ_MAX_RATIO (docs/formats.md, Limits) if the file is genuine"
                    )
            out: dict[str, np.ndarray] = {}
            for info in infos:
                key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                with z.open(info) as f:
                    out[key] = read_npy(f, info.file_size, f"{path}: {what} field {key!r}", objects=objects)
            return out
    except GshoiError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, zlib.error, OSError, EOFError, ...: not a valid npz
        raise FileFormatError(f"{path}: not a readable {what} .npz ({_safe_text(exc)})") from exc


def load_npy(path: str | Path, what: str, *, objects: Callable[[bytes, str], Any] | None = None):
    """The array of an ``.npy`` file, read as :func:`read_npy` reads an .npz member."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{what} {path} does not exist")
    try:
        with path.open("rb") as f:
            return read_npy(f, path.stat().st_size, f"{path}: {what}", objects=objects)
    except GshoiError:
        raise
    except Exception as exc:
        raise FileFormatError(f"{path}: not a readable {what} .npy ({_safe_text(exc)})") from exc


def read_json(path: str | Path):
    """The JSON document in ``path``; unreadable or malformed files raise :class:`FileFormatError`."""
    import json

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:  # ValueError: JSONDecodeError,
        # an integer of more than 4300 digits; RecursionError: nesting deeper than the parser's stack
        raise FileFormatError(f"{path}: not valid JSON ({_safe_text(exc)})") from exc


def json_default(o: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars as Python numbers, arrays (and
    tensors) as lists, anything else as its ``str``."""
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    return str(o)


def json_safe(x):
    """A JSON-safe copy of reports: NaN/inf become None, numpy scalars become Python numbers."""
    import math

    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer | np.bool_):
        return x.item()
    return x
