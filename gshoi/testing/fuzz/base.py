"""What a fuzz run is made of: samples, targets, outcomes, and the checks of a refusal and a result."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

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
