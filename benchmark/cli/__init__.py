"""The ``forscene-bench`` command line: ``main`` wires the sub-commands of ``data``, ``sunrgbd`` and ``train``."""

from benchmark.cli.app import main

__all__ = ["main"]
