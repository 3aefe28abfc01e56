"""The ``gshoi`` command line: one module per command group, argument parsing only (see main)."""

from gshoi.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
