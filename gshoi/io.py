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
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from gshoi.errors import FileFormatError, MissingFileError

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


def load_npz(path: str | Path, what: str) -> dict[str, np.ndarray]:
    """All arrays of an ``.npz`` file, read with ``allow_pickle=False``.

    ``what`` names the format in errors ("pose track", "pose PCA", ...): a missing file is a
    :class:`MissingFileError`, anything unreadable a :class:`FileFormatError`.
    """
    path = Path(path)
    if not path.exists():
        raise MissingFileError(f"{what} {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError: all "not a valid npz"
        raise FileFormatError(f"{path}: not a readable {what} .npz ({exc})") from exc


def read_json(path: str | Path):
    """The JSON document in ``path``; unreadable or malformed files raise :class:`FileFormatError`."""
    import json

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FileFormatError(f"{path}: not valid JSON ({exc})") from exc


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
