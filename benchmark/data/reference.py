"""The reference build of the standard preset: the dataset ID the committed results (``leaderboards/results/``)
are keyed to, and the one-line note a build prints when it made the standard preset but another ID.

The standard preset is procedural, 960 scenes, build seed 0, the default build settings. Its content is the same
on every machine but for the CPU: numpy's BLAS (OpenBLAS) picks its kernels by CPU, and the products of the
impulse's angular velocity round differently from one kernel to another; a few chaotic pushes then end elsewhere
(docs/dataset.md, "The CPU"). A build on such a machine is a dataset of another ID, which the leaderboard keeps
apart from the committed rows. The same preset built with the fixed arithmetic (``benchmark.arith``) has one ID,
:data:`FIXED_DATASET_ID`, on every CPU checked; a fixed build of another ID says that too.
"""

from __future__ import annotations

from benchmark.data.build import PRESETS, BuildConfig, build_digest
from benchmark.sources import ProceduralSource

# The standard preset as the committed results were built (leaderboards/results/3bf7692f6666/).
REFERENCE_DATASET_ID = "3bf7692f6666054debbb945ce11830ec920c59a42a8e64515127fb20dea241ee"
# The standard preset built with the fixed arithmetic (data build --arithmetic fixed; benchmark.arith): the same
# content on every CPU checked, and the table being re-run on it (leaderboards/results/655e35eaee5b/).
FIXED_DATASET_ID = "655e35eaee5b554adf1108e95acaad9c45840be27da24c39f3733a2abbc90d4e"


def _arithmetic(manifest: dict) -> str:
    return str((manifest.get("build") or {}).get("arithmetic", "numpy"))


def is_standard_build(manifest: dict) -> bool:
    """Whether ``manifest`` is a build of the standard preset: procedural, 960 scenes, the default build
    settings at seed 0 (its ``build_digest``), in either arithmetic."""
    if manifest.get("source") != "procedural":
        return False
    if (manifest.get("source_params") or {}).get("scenes") != PRESETS["standard"]:
        return False
    mode = _arithmetic(manifest)
    if mode not in ("numpy", "fixed"):
        return False
    standard = build_digest(ProceduralSource(scenes=PRESETS["standard"]), BuildConfig(seed=0, arithmetic=mode))
    return manifest.get("build_digest") == standard


def reference_note(manifest: dict) -> str | None:
    """The one-line note for a standard build whose dataset ID is not its arithmetic's known ID, else None."""
    got = str(manifest.get("dataset_id", ""))
    if not is_standard_build(manifest):
        return None
    if _arithmetic(manifest) == "fixed":
        if got == FIXED_DATASET_ID:
            return None
        return (f"note: this standard build with the fixed arithmetic has dataset ID {got[:12]}, not "
                f"{FIXED_DATASET_ID[:12]}, which every CPU checked so far builds: this CPU computes something the "
                "fixed arithmetic does not hold fixed (docs/dataset.md, 'The CPU'); please report it with the "
                "output of `python -c 'import numpy; numpy.show_runtime()'`")
    if got == REFERENCE_DATASET_ID:
        return None
    return (f"note: this standard build's dataset ID is {got[:12]}, not the reference {REFERENCE_DATASET_ID[:12]} "
            "the committed results are keyed to: this CPU's BLAS rounds some products differently and a few chaotic pushes end elsewhere (docs/dataset.md, 'The CPU'); runs on it "
            "form their own table, beside the committed rows, not in them; `data build --arithmetic fixed` builds "
            f"{FIXED_DATASET_ID[:12]} on any CPU, whose table is being re-run (leaderboards/README.md)")
