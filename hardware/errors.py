"""Errors of the hardware layer: a device that cannot be opened or stops answering.

They are :class:`gshoi.errors.GshoiError`, so the CLI prints them without a traceback. Bad
input that is not a device's fault keeps its own class (a malformed config file is a
:class:`gshoi.errors.FileFormatError`, a bad spec string a plain ``GshoiError``).
"""

from __future__ import annotations

from gshoi.errors import GshoiError


class DeviceError(GshoiError):
    """A device could not be opened or does not answer; the message says what to check."""


class NoResponseError(DeviceError):
    """A device was opened but gave nothing usable in time (no servo answered, no hand frames)."""
