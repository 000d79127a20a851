"""Does a build's content depend on the CPU's BLAS kernel? Build one preset once per OpenBLAS kernel and compare.

    python experiments/build_identity.py --preset tiny --cores Haswell Nehalem Prescott --out /tmp/identity
    python experiments/build_identity.py --preset tiny --arithmetic fixed --cores Haswell Nehalem Prescott \
        Haswell:v2 --out /tmp/identity-fixed

Each build runs in its own process with ``OPENBLAS_CORETYPE`` set (OpenBLAS reads it when numpy loads it), so
one machine stands in for CPUs of other kernels; name only kernels this CPU can run (a kernel of instructions it
lacks dies on its first product). ``CORE:v2`` also holds numpy's own SIMD loops to their x86-64-v2 baseline
(``NPY_DISABLE_CPU_FEATURES=X86_V3``). ``--arithmetic`` is the build's (``benchmark.arith``). It prints each kernel's dataset ID, then, for each build of another ID than the
first, the push-table columns that differ and in how many rows. ``--against DIR`` compares each build's test
labels with those of a dataset folder, or of a results record's predictions file, instead of building one
(docs/dataset.md, "The CPU").
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

from benchmark.data.build import PRESETS
from benchmark.data.format import LABEL_COLUMNS


def build(preset: str, core: str, out: Path, arithmetic: str = "numpy") -> str:
    """The dataset ID of ``preset`` built into ``out`` with OpenBLAS's ``core`` kernels (``CORE:v2``: numpy's
    SIMD loops at their baseline too)."""
    if not (out / "manifest.json").exists():
        kernel, _, level = core.partition(":")
        env = {**os.environ, "OPENBLAS_CORETYPE": kernel, **({"NPY_DISABLE_CPU_FEATURES": "X86_V3"} if level else {})}
        cli = "import sys; from benchmark.cli import main; sys.exit(main())"
        subprocess.run([sys.executable, "-c", cli, "data", "build", "--preset", preset, "--out", str(out), "--quiet",
                        "--arithmetic", arithmetic], env=env, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "manifest.json").read_text())["dataset_id"]


def differing_columns(a: Path, b: Path) -> dict[str, int]:
    """{push-table column: rows that differ} between two builds of the same scenes."""
    ta, tb = (pd.read_parquet(p / "pushes.parquet").set_index("push_id").sort_index() for p in (a, b))
    return {c: n for c in ta.columns if (n := int((ta[c].astype(str) != tb[c].astype(str)).sum()))}


def test_labels(path: Path) -> pd.DataFrame:
    """The test labels (push_id index, label_0..5) of a dataset folder or a results record's parquet."""
    table = pd.read_parquet(path if path.suffix == ".parquet" else path / "pushes.parquet")
    if "split" in table.columns:
        table = table[table["split"] == "test"]
    return table.set_index("push_id")[list(LABEL_COLUMNS)].sort_index()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=sorted(PRESETS), default="tiny")
    ap.add_argument("--cores", nargs="+", default=["Haswell", "Nehalem", "Prescott"])
    ap.add_argument("--arithmetic", choices=("numpy", "fixed"), default="numpy", help="the build's (benchmark.arith)")
    ap.add_argument("--out", type=Path, required=True, help="a folder for the builds (one per kernel)")
    ap.add_argument("--against", type=Path, help="a dataset folder or results .parquet to compare test labels with")
    args = ap.parse_args()
    ids = {core: build(args.preset, core, args.out / core.replace(":", "-"), args.arithmetic) for core in args.cores}
    first = args.cores[0]
    for core, dataset_id in ids.items():
        print(f"{core:>10}: dataset ID {dataset_id[:12]}")
    for core in args.cores[1:]:
        if ids[core] != ids[first]:
            diff = differing_columns(args.out / first.replace(":", "-"), args.out / core.replace(":", "-"))
            print(f"{core} against {first}: {diff}")
    if args.against is not None:
        ref = test_labels(args.against)
        for core in args.cores:
            mine = test_labels(args.out / core.replace(":", "-"))
            shared = mine.index.intersection(ref.index)
            flipped = int((mine.loc[shared].values != ref.loc[shared].values).any(axis=1).sum())
            print(f"{core}: {flipped} of the {len(shared)} test pushes it shares with {args.against} have another "
                  "label")
    return 0


if __name__ == "__main__":
    sys.exit(main())
