"""Parsers of command-line values shared by the sub-commands (each names its option in the error)."""

from __future__ import annotations

import argparse
import math

from benchmark.errors import UserError

QUIET_HELP = "no progress bar or progress lines: only what the command reports"


def add_quiet(parser: argparse.ArgumentParser, *, was_no_progress: bool = False, default=False) -> None:
    """``--quiet`` (dest ``quiet``), the one name of every command that shows progress. ``was_no_progress``: also
    take the option's old name ``--no-progress`` (deprecated, hidden from the help) so that scripts keep working.
    ``default``: ``argparse.SUPPRESS`` for a sub-command's copy of a parent's option (``sweep grid``)."""
    parser.add_argument("--quiet", action="store_true", default=default, help=QUIET_HELP)
    if was_no_progress:
        parser.add_argument("--no-progress", dest="quiet", action="store_true", default=default, help=argparse.SUPPRESS)


def parse_vector(text: str, n: int, name: str) -> list[float]:
    """'1,2,3' -> [1.0, 2.0, 3.0]; a UserError naming the option ``name`` otherwise."""
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UserError(f"{name}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise UserError(f"{name}: expected {n} finite comma-separated numbers, got {text!r}")
    return values
