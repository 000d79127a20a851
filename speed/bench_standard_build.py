"""The standard dataset's build time on this machine, beside a physics reference measured in the same run.

    .venv/bin/python speed/bench_standard_build.py [--preset standard] [--workers 2] [--out bench_standard]

* build: wall time of ``forscene-bench data build --preset P`` with ``--workers`` processes into a fresh folder
  (target for ``standard``: <= 15 min on 2 cores), the dataset ID, counts and the shares of each event;
* phases: the builder's worker timed phase by phase in one process on the first ``--phase-scenes`` val / test
  scenes (render, pushes with events, free-space labels, outcome re-simulations, writing), so a slow build can
  be attributed;
* reference: raw pybullet ticks per second of one fixed procedural room (no bookkeeping), before and after the
  build: the build time divided by the reference tick time is comparable across machines and days.

The figures go to docs/experiments/ with the date and what else ran on the machine.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark.data.build import PRESETS, BuildConfig, build_dataset, build_digest, build_shard  # noqa: E402
from benchmark.data.format import package_versions  # noqa: E402
from benchmark.sources import ProceduralSource  # noqa: E402


def reference_tick_s(ticks: int = 600) -> float:
    """Seconds per raw ``stepSimulation`` of the settled proc-000000 room (every body as the builder makes it)."""
    import pybullet as p

    from benchmark.data.build import scene_rng
    from benchmark.scenes.procedural import generate_scene
    from benchmark.sim.physics import Simulator

    scene = generate_scene("proc-000000", scene_rng(0, "proc-000000").spawn(3)[0].spawn(2)[0])
    with Simulator(scene) as sim:
        t0 = time.perf_counter()
        for _ in range(ticks):
            p.stepSimulation(physicsClientId=sim.client)
        return (time.perf_counter() - t0) / ticks


def phases(n: int, config: BuildConfig) -> dict:
    import tempfile

    source = ProceduralSource(scenes=max(n * 2, 10))
    ids = [s for s in source.scene_ids() if source.split_of(s, config.seed) != "train"][:n]
    out = Path(tempfile.mkdtemp(prefix="forscene-phases-"))
    timings: dict = {}
    try:
        for sid in ids:
            build_shard(source, sid, config, out, build_digest(source, config), timings)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    per_scene = {k: round(v / timings["scenes"], 3) for k, v in timings.items() if k.endswith("_s")}
    return {"scenes": timings["scenes"], "pushes": timings["pushes"], "seconds_per_val_test_scene": per_scene}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="standard", choices=sorted(PRESETS))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="bench_standard")
    ap.add_argument("--phase-scenes", type=int, default=4)
    ap.add_argument("--keep", action="store_true", help="keep the built dataset (default: delete it)")
    args = ap.parse_args(argv)
    config = BuildConfig(seed=0)
    before = reference_tick_s()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    manifest = build_dataset(ProceduralSource(scenes=PRESETS[args.preset]), out, config, workers=args.workers,
                             progress=True)
    wall = time.perf_counter() - t0
    after = reference_tick_s()
    import pandas as pd

    table = pd.read_parquet(out / "pushes.parquet")
    events = {c: round(100 * float(table[c].mean()), 1) for c in
              ("moved", "touched_wall", "touched_object", "fell", "toppled", "scene_decided")}
    summary = {
        "preset": args.preset, "workers": args.workers, "build_s": round(wall, 1),
        "dataset_id": manifest["dataset_id"], "checksum": manifest["checksum"], "counts": manifest["counts"],
        "events_percent": events,
        "reference_tick_us": [round(1e6 * before, 1), round(1e6 * after, 1)],
        "build_in_reference_ticks": round(wall / ((before + after) / 2)),
        "phases": phases(args.phase_scenes, config),
        "versions": package_versions(),
    }
    print(json.dumps(summary, indent=1))
    if not args.keep:
        shutil.rmtree(out, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
