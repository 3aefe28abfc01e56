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
from collections.abc import Callable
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
        text = path.read_text()
        data = yaml.load(text, Loader=_safe_loader(yaml))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError, yaml.YAMLError) as exc:
        # ValueError: an integer of more than 4300 digits; RecursionError: very deep nesting
        raise FileFormatError(f"{path}: not a readable {what} YAML file ({str(exc)[:300]})") from exc
    check_object_graph(data, str(path), max_items=2 * len(text) + 10_000, what=f"{what} YAML file")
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


def finite_number(v: Any) -> bool:
    """True for an int or a float (not a bool) that is finite as a float: YAML and JSON give Python
    ints of any size, and ``math.isfinite`` raises OverflowError (``np.isfinite`` TypeError) beyond
    ±1.8e308."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return False
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _items(x: Any) -> list[tuple[Any, Any]] | None:
    """(label, item) pairs of a container: dict values by key (keys labelled by themselves), sequence
    items by index; None for a leaf."""
    if isinstance(x, dict):
        return [(k, v) for k, v in x.items()] + [(f"<key {k!r:.20}>", k) for k in x]
    if isinstance(x, list | tuple):
        return list(enumerate(x))
    if isinstance(x, set | frozenset):
        return [("<item>", v) for v in x]
    return None


def _path(labels: list) -> str:
    out = ""
    for k in labels:
        out += f"[{k}]" if isinstance(k, int) else f".{k}" if out else str(k)
    return out or "the top level"


def check_object_graph(
    obj: Any,
    source: str,
    *,
    max_items: int,
    max_depth: int = 100,
    what: str = "file",
    children: Callable[[Any], list[tuple[Any, Any]] | None] = _items,
) -> None:
    """Refuse loaded data (YAML, pickles) that is nested deeper than ``max_depth``, contains itself,
    or whose shared references (YAML aliases, pickle memo) expand it beyond ``max_items`` items:
    code that walks or prints it (``repr``, ``np.asarray``) would never finish. Errors name the
    place (``chains.thumb.joints[2].name``).

    Iterative; each container is visited once and its expanded size remembered.
    """
    sizes: dict[int, int] = {}
    open_: set[int] = set()  # containers whose items are being visited: meeting one again is a cycle
    keep: list[Any] = []  # hold the visited objects so that their ids stay unique
    stack: list[tuple[Any, list, bool]] = [(obj, [], False)]
    while stack:
        x, where, done = stack.pop()
        items = children(x)
        if items is None or (id(x) in sizes and not done):
            continue
        if done:
            open_.discard(id(x))
            sizes[id(x)] = total = 1 + sum(sizes.get(id(c), 1) for _, c in items)
            if total > max_items:
                raise FileFormatError(
                    f"{source}: {_path(where)}: the {what}'s shared references (aliases) expand it to "
                    f"more than {max_items} items (a bomb?); refused"
                )
            continue
        if len(where) > max_depth:
            raise FileFormatError(
                f"{source}: the {what} nests containers more than {max_depth} levels deep "
                f"(at {_path(where[:5])}...)"
            )
        sizes[id(x)] = 1
        open_.add(id(x))
        keep.append(x)
        stack.append((x, where, True))
        for label, c in items:
            if id(c) in open_:
                raise FileFormatError(f"{source}: {_path([*where, label])}: the {what} holds a container "
                                      "that contains itself")  # fmt: skip
            if children(c) is not None:
                stack.append((c, [*where, label], False))


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother = 2, 60, 60
_REPR.maxdict = _REPR.maxlist = _REPR.maxtuple = _REPR.maxset = 6


def short_repr(value: Any) -> str:
    """``repr(value)`` cut to a few dozen characters and levels: safe in messages about any input
    (a YAML alias bomb's repr would never finish)."""
    text = _REPR.repr(value)
    return text if len(text) <= 120 else text[:117] + "..."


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
        if not -(2**63) <= value < 2**63:
            raise bad("an integer within ±2^63")
        return int(value)
    if isinstance(current, float) or hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise bad("a number")
        if not finite_number(value):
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
