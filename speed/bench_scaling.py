"""Data-build scaling: one local worker, two local workers and Ray, on the same scenes, in one run.

    .venv/bin/python speed/bench_scaling.py [--scenes 40] [--workers 1 2] [--ray-cpus 2] [--out bench_out]

For each engine the same ``--scenes`` procedural build (seed 0) is made from nothing into a temporary folder
and timed end to end (``build_dataset``: scenes, pushes, table, manifest). Reported per engine: wall time,
pushes / s, speed-up and parallel efficiency against the one-worker build measured in the same run
(efficiency = speed-up / workers), whether its checksum equals the one-worker build's, and the paper-scale
build (10,000 scenes, ~65,000 pushes) extrapolated from its seconds per scene. Ray's start-up
(``ray.init(num_cpus=...)``, a local instance) is timed apart and left out of the build time: on a cluster it
is paid once, not per build. Ray rows need the extra (``pip install -e '.[ray]'``); without it they are skipped
with a note.

Writes ``bench_out/bench_scaling.json`` (figures, seed, scene count, package versions).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark.data.build import BuildConfig, build_dataset
from benchmark.data.format import package_versions
from benchmark.files.atomic import write_json
from benchmark.sources import ProceduralSource

PAPER_SCENES = 10_000  # the paper-scale build (paper: 10,335 SUN RGB-D images, 65k pushes)


def timed_build(scenes: int, workers: int, engine: str) -> dict:
    out = Path(tempfile.mkdtemp(prefix="forscene-scaling-"))
    try:
        t = time.perf_counter()
        manifest = build_dataset(ProceduralSource(scenes=scenes), out / "ds", BuildConfig(seed=0), workers=workers,
                                 progress=False, engine=engine)
        wall = time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)
    pushes = manifest["counts"]["pushes"]
    return {"engine": engine, "workers": workers, "wall_s": round(wall, 2), "pushes": pushes,
            "pushes_per_s": round(pushes / wall, 1), "s_per_scene": wall / scenes, "checksum": manifest["checksum"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--ray-cpus", type=int, default=2, help="CPUs of the local Ray instance (0: no Ray row)")
    ap.add_argument("--out", default="bench_out")
    args = ap.parse_args()
    if 1 not in args.workers:
        args.workers = [1, *args.workers]

    rows = [timed_build(args.scenes, w, "local") for w in sorted(args.workers)]
    ray_note = None
    if args.ray_cpus > 0:
        try:
            import ray
        except ImportError:
            ray_note = "Ray not installed (pip install -e '.[ray]'): no Ray row"
        else:
            t = time.perf_counter()
            ray.init(num_cpus=args.ray_cpus, include_dashboard=False, log_to_driver=False)
            startup = time.perf_counter() - t
            try:
                row = timed_build(args.scenes, args.ray_cpus, "ray")
            finally:
                ray.shutdown()
            row["ray_startup_s"] = round(startup, 2)
            rows.append(row)

    base = rows[0]
    for r in rows:
        r["speedup"] = round(base["wall_s"] / r["wall_s"], 2)
        r["efficiency"] = round(r["speedup"] / r["workers"], 2)
        r["same_checksum"] = r["checksum"] == base["checksum"]
        r["paper_scale_min"] = round(r.pop("s_per_scene") * PAPER_SCENES / 60, 1)

    print(f"{args.scenes} procedural scenes, seed 0, {os.cpu_count()} CPUs on this machine")
    print(f"{'engine':8s} {'workers':>7s} {'wall s':>8s} {'pushes/s':>9s} {'speed-up':>9s} {'efficiency':>10s} "
          f"{'checksum =':>10s} {'10k scenes, min':>16s}")
    for r in rows:
        print(f"{r['engine']:8s} {r['workers']:7d} {r['wall_s']:8.1f} {r['pushes_per_s']:9.1f} {r['speedup']:9.2f} "
              f"{r['efficiency']:10.2f} {r['same_checksum']!s:>10s} {r['paper_scale_min']:16.1f}"
              + (f"   (Ray start-up {r['ray_startup_s']:.1f} s, not counted)" if "ray_startup_s" in r else ""))
    if ray_note:
        print(ray_note)
    result = {"scenes": args.scenes, "seed": 0, "cpus": os.cpu_count(), "rows": rows, "note": ray_note,
              "package_versions": package_versions(), "date": time.strftime("%Y-%m-%d")}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    write_json(Path(args.out) / "bench_scaling.json", result)
    print(f"wrote {Path(args.out) / 'bench_scaling.json'}")


if __name__ == "__main__":
    main()
