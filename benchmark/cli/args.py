"""Parsers of command-line values shared by the sub-commands (each names its option in the error)."""

from __future__ import annotations

import math

from benchmark.errors import UserError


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
