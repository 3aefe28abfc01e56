"""One way to read YAML configuration: a file into plain data, and plain data into dataclasses.

Every YAML file gshoi reads (simulation settings, dataset presets, servo hands, robot
kinematics, HID layouts, retargeting) goes through :func:`read_yaml`, so a missing or
malformed file always gives the same kind of error naming the file. Configs that are
dataclasses are filled by :func:`update_dataclass` / :func:`dataclass_from_dict`, which
check every key and type and name the offending field (``stability.duration_s``).
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from gshoi.errors import FileFormatError, MissingFileError

T = TypeVar("T")


def read_yaml(path: str | Path, what: str, *, mapping: bool = True, hint: str = "") -> Any:
    """The data in YAML file ``path`` (``what`` names the format in errors: "servo config").

    A missing file raises :class:`MissingFileError` (with ``hint``, e.g. where an example
    lives); unreadable YAML, or with ``mapping=True`` anything but a mapping at the top
    level, raises :class:`FileFormatError`. An empty file is an empty mapping.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"{what} {path} does not exist" + (f" ({hint})" if hint else ""))
    try:
        data = yaml.load(path.read_text(), Loader=_safe_loader(yaml))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, yaml.YAMLError) as exc:
        # ValueError: an integer of more than 4300 digits; RecursionError: very deep nesting
        raise FileFormatError(f"{path}: not a readable {what} YAML file ({str(exc)[:300]})") from exc
    if data is None and mapping:
        return {}
    if mapping and not isinstance(data, dict):
        raise FileFormatError(f"{path}: a {what} file must hold a mapping, got {type(data).__name__}")
    return data


def _safe_loader(yaml):
    """libyaml's safe loader where available: fast, and it refuses nesting beyond 1,000 levels (the
    pure-Python scanner takes seconds on a 10 kB file of nested brackets); else the Python one."""
    return getattr(yaml, "CSafeLoader", None) or yaml.SafeLoader


def _field_types(obj: Any) -> dict[str, Any]:
    try:
        return typing.get_type_hints(type(obj))
    except (NameError, TypeError):  # unresolvable annotations: fall back to the current values
        return {}


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 3, 60, 60
_REPR.maxdict = _REPR.maxlist = _REPR.maxtuple = _REPR.maxset = 6


def short_repr(value: Any) -> str:
    """``repr(value)`` cut to a few dozen characters and levels: safe in messages about any input
    (a YAML alias bomb's repr would never finish)."""
    return _REPR.repr(value)


def _convert(value: Any, current: Any, hint: Any, path: str, source: str) -> Any:
    """``value`` from YAML, converted to the type of the field (its annotation, else its value)."""

    def bad(kind: str) -> FileFormatError:
        return FileFormatError(f"{source}: {path} = {short_repr(value)} is not {kind}")

    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        hint = rest[0] if len(rest) == 1 else None
        origin, args = typing.get_origin(hint), typing.get_args(hint)
    if value is None:
        if current is None or hint is None:
            return None
        raise bad("allowed to be empty")
    if isinstance(current, bool) or hint is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if isinstance(current, int) or hint is int:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad("an integer")
        if isinstance(value, float) and not value.is_integer():  # also NaN and ±inf
            raise bad("an integer")
        return int(value)
    if isinstance(current, float) or hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad("a number")
        if not math.isfinite(value):
            raise bad("a finite number")
        return float(value)
    if isinstance(current, str) or hint is str:
        if not isinstance(value, str | int | float) or isinstance(value, bool):
            raise bad("a string")
        return str(value)
    if isinstance(current, tuple) or origin is tuple:
        if not isinstance(value, list | tuple):
            raise bad("a list")
        if isinstance(current, tuple) and current and (not args or args[-1] is not Ellipsis):
            if len(value) != len(current):
                raise bad(f"a list of {len(current)} values")
            hints = args if len(args) == len(current) else (None,) * len(current)
            return tuple(
                _convert(v, c, h, f"{path}[{i}]", source)
                for i, (v, c, h) in enumerate(zip(value, current, hints, strict=True))
            )
        item = args[0] if args else None
        return tuple(_convert(v, None, item, f"{path}[{i}]", source) for i, v in enumerate(value))
    if isinstance(current, dict) or origin is dict:
        # A dict with default entries has fixed keys (merged entry by entry); an empty one is free-form.
        if not isinstance(value, dict):
            raise bad("a mapping")
        item = args[1] if len(args) == 2 else None
        known = dict(current or {})
        merged = dict(known)
        for k, v in value.items():
            if known and k not in known:
                name = k if isinstance(k, str) and len(k) <= 60 else short_repr(k)
                raise FileFormatError(f"{source}: unknown key {path}.{name}; known: {sorted(known)}")
            merged[k] = _convert(v, known.get(k), item, f"{path}.{k}", source)
        return merged
    if isinstance(current, list) or origin is list:
        if not isinstance(value, list):
            raise bad("a list")
        return list(value)
    return value


def update_dataclass(obj: T, data: Any, source: str, where: str = "") -> T:
    """Overwrite fields of the dataclass ``obj`` from the mapping ``data``, recursively; returns ``obj``.

    Unknown keys, wrong types and wrong list lengths raise :class:`FileFormatError` naming
    ``source`` (the file, or "overrides") and the dotted field path. Nested dataclass
    fields are updated in place; ``__post_init__`` validation runs again on the result.
    """
    if not isinstance(data, dict):
        raise FileFormatError(
            f"{source}: {where or 'the top level'} must be a mapping, got {type(data).__name__}"
        )
    fields = {f.name: f for f in dataclasses.fields(obj) if f.init}
    hints = _field_types(obj)
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        if not isinstance(key, str) or key not in fields:
            raise FileFormatError(f"{source}: unknown setting {short_repr(path)}; known: {sorted(fields)}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            update_dataclass(current, value, source, path)
        else:
            setattr(obj, key, _convert(value, current, hints.get(key), path, source))
    post = getattr(obj, "__post_init__", None)
    if post is not None:
        try:
            post()
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"{source}: {where or 'settings'}: {exc}") from exc
    return obj


def dataclass_from_dict(cls: type[T], data: Any, source: str) -> T:
    """A default ``cls()`` updated from ``data`` (see :func:`update_dataclass`)."""
    return update_dataclass(cls(), data, source)


def load_dataclass(cls: type[T], path: str | Path, what: str, *, section: str | None = None) -> T:
    """``cls`` from a YAML file: the whole mapping, or the one under ``section`` when present."""
    data = read_yaml(path, what)
    if section is not None and isinstance(data.get(section), dict):
        data = data[section]
    return dataclass_from_dict(cls, data, str(path))
