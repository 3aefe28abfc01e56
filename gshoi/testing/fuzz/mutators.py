"""Mutators that apply to any file (bytes) and to JSON/YAML trees."""

from __future__ import annotations

import collections
import copy
import json
import re
from collections.abc import Sequence
from typing import Any

from gshoi.testing.fuzz.base import Edit, FileMutator, Rng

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


def insert_bytes(b: bytes, rng: Rng) -> Edit | None:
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
    insert_bytes,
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


def shared_bomb(depth: int = 40) -> list:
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


def json_mutator(b: bytes, rng: Rng) -> Edit | None:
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


def yaml_mutator(b: bytes, rng: Rng) -> Edit | None:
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
