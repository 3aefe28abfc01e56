"""The ``gshoi`` command: the one composition root (docs/architecture.md).

Each command group is a module of :mod:`gshoi.cli` with ``register(subparsers)``; it parses
arguments and calls into the library. Registration imports only argparse-level code: torch,
mujoco and the device packages are imported inside the handlers that need them, and ``sim``
and ``hardware`` are imported only here, in the CLI, lazily.

Command names are ``gshoi <verb>`` for the main jobs (demo, denoise, evaluate, train,
render, teleop) and ``gshoi <group> <verb>`` for the rest (hand, object, dataset, sim, servo,
tracker, emulate). Older spellings stay as hidden aliases for one release
(:data:`ALIASES`). User errors (:class:`gshoi.errors.GshoiError`) are printed without a
traceback and exit 2. A long command (``dataset make``, ``train``) stopped cleanly by
``--max-seconds`` or SIGTERM (:class:`gshoi.errors.Stopped`) prints ``gshoi: stopped: ...`` and
exits 3; rerunning the same command resumes it.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from gshoi.cli import (
    dataset,
    demo,
    denoise,
    emulate,
    evaluate,
    hand,
    render,
    servo,
    sim,
    teleop,
    teleop_export,
    tracker,
    train,
)
from gshoi.cli import object as object_cmd
from gshoi.errors import GshoiError, Stopped

log = logging.getLogger("gshoi")

#: Command modules in the order ``gshoi --help`` lists them.
COMMANDS = (
    demo,
    denoise,
    evaluate,
    train,
    render,
    teleop,
    teleop_export,
    hand,
    object_cmd,
    dataset,
    sim,
    servo,
    tracker,
    emulate,
)


#: Hidden old spellings → the arguments they stand for (kept for one release).
ALIASES: dict[str, tuple[str, ...]] = {"sim-eval": ("sim", "eval"), "sim-grasp": ("sim", "grasp")}


def build_parser() -> argparse.ArgumentParser:
    from gshoi.versions import version_line

    parser = argparse.ArgumentParser(
        prog="gshoi", description="gshoi: denoise, render and check hand-object grasps."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--version", action="version", version=version_line(), help="versions, then exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in COMMANDS:
        module.register(sub)
    return parser


def _expand_alias(argv: list[str]) -> list[str]:
    """``gshoi sim-eval ...`` → ``gshoi sim eval ...`` (with a deprecation warning)."""
    for i, arg in enumerate(argv):
        if arg.startswith("-"):
            continue
        if arg in ALIASES:
            new = ALIASES[arg]
            log.warning("'gshoi %s' is deprecated; use 'gshoi %s'", arg, " ".join(new))
            return [*argv[:i], *new, *argv[i + 1 :]]
        return argv
    return argv


def main(argv: Sequence[str] | None = None) -> int:
    raw = list(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(
        level=logging.DEBUG if "-v" in raw or "--verbose" in raw else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    parser = build_parser()
    args = parser.parse_args(_expand_alias(raw))
    try:
        return int(args.func(args) or 0)
    except Stopped as exc:  # a clean stop at --max-seconds / SIGTERM: resumable
        print(f"gshoi: stopped: {exc}", file=sys.stderr)
        return Stopped.exit_code
    except GshoiError as exc:
        print(f"gshoi: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # e.g. `gshoi hand info | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
