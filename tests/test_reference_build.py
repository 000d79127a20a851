"""The standard preset's reference build: a build of the standard preset that comes out with another dataset ID
says so in one line, and the committed results are keyed to the reference ID the code names. And the known
defect behind such builds: the content depends on the CPU's BLAS kernel (docs/dataset.md, "The CPU")."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from benchmark.data.build import PRESETS, BuildConfig, build_digest
from benchmark.data.reference import FIXED_DATASET_ID, REFERENCE_DATASET_ID, reference_note
from benchmark.sources import ProceduralSource

RESULTS = Path(__file__).resolve().parents[1] / "leaderboards" / "results"
OTHER_ID = "f3cf5859ab7404e1f3e8e2da91e556fca4d518855f91ed10320a74c9b2dcbb04"  # what a Zen 3 CPU built


def manifest(dataset_id: str, scenes: int = 960, seed: int = 0, source: str = "procedural",
             arithmetic: str = "numpy") -> dict:
    """A manifest's identity fields as a build of ``scenes`` procedural scenes writes them."""
    config = BuildConfig(seed=seed, arithmetic=arithmetic)
    return {"source": source, "dataset_id": dataset_id, "seed": seed, "source_params": {"scenes": scenes},
            "build": config.to_dict(), "build_digest": build_digest(ProceduralSource(scenes=scenes), config)}


def test_a_standard_build_of_another_id_says_so_naming_both_ids():
    note = reference_note(manifest(OTHER_ID))
    assert note is not None and "\n" not in note
    assert "f3cf5859ab74" in note and "3bf7692f6666" in note and "docs/dataset.md" in note
    assert "--arithmetic fixed" in note and "655e35eaee5b" in note  # where a CPU-independent build is


def test_a_fixed_arithmetic_standard_build_of_another_id_says_so():
    assert reference_note(manifest(FIXED_DATASET_ID, arithmetic="fixed")) is None
    assert reference_note(manifest(REFERENCE_DATASET_ID, arithmetic="fixed")) is not None  # the numpy ID: not it
    note = reference_note(manifest(OTHER_ID, arithmetic="fixed"))
    assert note is not None and "\n" not in note
    assert "fixed arithmetic" in note and "f3cf5859ab74" in note and "655e35eaee5b" in note
    assert reference_note(manifest(OTHER_ID, scenes=PRESETS["tiny"], arithmetic="fixed")) is None


def test_no_note_for_the_reference_itself_nor_for_a_build_that_is_not_the_standard_preset():
    assert reference_note(manifest(REFERENCE_DATASET_ID)) is None
    assert reference_note(manifest(OTHER_ID, scenes=PRESETS["tiny"])) is None  # another preset: another dataset
    assert reference_note(manifest(OTHER_ID, seed=1)) is None  # another build seed
    assert reference_note(manifest(OTHER_ID, source="sunrgbd")) is None
    edited = {**manifest(OTHER_ID), "build_digest": "0" * 16}  # other physics or force settings
    assert reference_note(edited) is None


def test_the_committed_results_are_keyed_to_the_reference_or_the_fixed_id():
    """Every record folder is the reference build's or the fixed arithmetic's (the table being re-run on it), and
    every record in a folder carries that folder's whole ID: a run on another build cannot slip into either."""
    folders = sorted(p.name for p in RESULTS.iterdir() if p.is_dir())
    assert REFERENCE_DATASET_ID[:12] in folders, folders
    assert set(folders) <= {REFERENCE_DATASET_ID[:12], FIXED_DATASET_ID[:12]}, folders
    for full in (REFERENCE_DATASET_ID, FIXED_DATASET_ID):
        records = sorted((RESULTS / full[:12]).glob("*/*.json"))
        assert {json.loads(r.read_text())["dataset_id"] for r in records} <= {full}
    assert sorted((RESULTS / REFERENCE_DATASET_ID[:12]).glob("*/*.json"))


BUILD = ("import sys; from benchmark.data.build import BuildConfig, OutcomeConfig, build_dataset; "
         "from benchmark.sources import ProceduralSource; "
         "m = build_dataset(ProceduralSource(scenes=3), sys.argv[1], BuildConfig(seed=0, "
         "outcomes=OutcomeConfig(samples=2), arithmetic=sys.argv[2]), workers=1, progress=False); "
         "print(m['dataset_id'])")


def _openblas() -> bool:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return False
    import numpy  # noqa: F401  (loads its BLAS, so threadpoolctl sees it)

    return any(i.get("internal_api") == "openblas" for i in threadpool_info())


KNOWN = pytest.mark.xfail(strict=True, reason="known: with numpy's arithmetic the impulse's angular velocity and the "
                          "lengths the build records are BLAS products, whose rounding is the kernel's (docs/dataset.md, "
                          "'The CPU'); the fixed arithmetic passes")


@pytest.mark.skipif(platform.machine() != "x86_64" or not _openblas(),
                    reason="OPENBLAS_CORETYPE picks x86-64 OpenBLAS kernels")
@pytest.mark.parametrize("arithmetic", [pytest.param("numpy", marks=KNOWN), "fixed"])
def test_the_content_does_not_depend_on_the_blas_kernel(tmp_path, arithmetic):
    """Two 3-scene builds, one under OpenBLAS's SSE3 kernels, one under its SSE4.2 kernels with numpy's own SIMD
    loops held to their x86-64-v2 baseline: the same dataset ID (pixels, trajectories, labels, outcomes)."""
    ids = {}
    for core, extra in (("Prescott", {}), ("Nehalem", {"NPY_DISABLE_CPU_FEATURES": "X86_V3"})):
        env = {**os.environ, "OPENBLAS_CORETYPE": core, **extra}  # both run on every x86-64 CPU the suite runs on
        proc = subprocess.run([sys.executable, "-c", BUILD, str(tmp_path / core), arithmetic], capture_output=True,
                              text=True, env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        ids[core] = proc.stdout.split()[-1]
    assert ids["Prescott"] == ids["Nehalem"], ids


def test_data_build_prints_the_note_for_a_standard_build_of_another_id(monkeypatch, tmp_path, capsys):
    """The wiring: ``data build`` (the standard preset by default) prints the note on stderr, one line, exit 0."""
    import benchmark.data.build as build_module
    from benchmark import cli

    made = {**manifest(OTHER_ID), "checksum": "c" * 64,
            "counts": {"scenes": 960, "pushes": 1, "pushes_by_split": {"test": 1}}}
    monkeypatch.setattr(build_module, "build_dataset", lambda *a, **k: made)  # no 20-minute build in the suite
    assert cli.main(["data", "build", "--out", str(tmp_path / "standard"), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert "dataset ID f3cf5859ab74" in out
    notes = [line for line in err.splitlines() if line.startswith("note: this standard build")]
    assert len(notes) == 1 and "3bf7692f6666" in notes[0]
