"""User-facing errors. Each message names the input, what is wrong and how to fix it.

The CLI prints a :class:`GshoiError` without a traceback and exits with status 2; a long
command stopped at its time limit (:class:`Stopped`) exits with status 3.
"""

from __future__ import annotations


class GshoiError(Exception):
    """Base class of every error caused by user input or environment."""


class ShapeError(GshoiError, ValueError):
    """A tensor or array argument has the wrong shape."""


class FileFormatError(GshoiError):
    """A file exists but its content is malformed or unsupported."""


class MissingFileError(GshoiError, FileNotFoundError):
    """A required file does not exist."""


class Stopped(GshoiError):
    """A long-running command stopped cleanly before finishing (``--max-seconds`` or SIGTERM).

    Everything finished so far is on disk and the same command resumes; ``result`` holds what the
    command has to report so far (the manifest, the training summary). The CLI exits with
    :attr:`exit_code` (3).
    """

    exit_code = 3

    def __init__(self, message: str, result: dict | None = None) -> None:
        super().__init__(message)
        self.result = result


class MissingDependencyError(GshoiError, ImportError):
    """An optional package is needed; the message names the extra to install."""


class UnsafePickleError(FileFormatError):
    """A pickle asked for a class outside the allow-list and was refused."""


def require(module: str, extra: str):
    """Import an optional module or raise an error that names ``pip install gshoi[extra]``."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"this feature needs the Python module {module!r}: pip install 'gshoi[{extra}]'"
        ) from exc
