"""Scenes per second for the SUN RGB-D path: read + rebuild + settle (no pushes), one process.

Stages timed per scene, wall clock and CPU time of this process (CPU time does not depend on how busy the
machine is; numpy's threads can make it exceed wall time):
  scan     finding the folder and reading its annotations, camera and layout, support policy applied
           (what ``SunRgbdSource.scene_ids()`` does for every scene in the main process)
  images   decoding the JPEG and the depth PNG, box-ray instance mask (``load_images``; in the workers)
  settle   building the pybullet scene and settling it (``Simulator(scene)``; in the workers)

Two sets of scenes: the real fixture scene ``kv1/b3dodata/img_0063`` (7 boxes, 561x427), copied ``--copies``
times into a temporary root, and ``--procedural`` procedural scenes exported in the SUN RGB-D layout
(25-60 boxes, 640x480). Compare with the push-simulation figures of ``speed/bench_data.py``.

    .venv/bin/python speed/bench_sunrgbd.py [--copies 20] [--procedural 10]

The last line printed is a one-line JSON summary.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

try:
    import benchmark  # noqa: F401  (installed with `pip install -e .`)
except ImportError:  # run from a plain checkout
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark.sim.physics import PhysicsConfig, Simulator
from benchmark.scenes.sunrgbd import SunRgbdSource, export_scene, load_images

FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "sunrgbd" / "kv1" / "b3dodata" / "img_0063"


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def time_root(root: Path) -> dict:
    """Wall and CPU milliseconds per scene for each stage (CPU time is robust to a busy machine)."""
    wall = {"scan": 0.0, "images": 0.0, "settle": 0.0}
    cpu = dict(wall)
    w0, c0 = _clock()
    source = SunRgbdSource(root, split_file=None)
    ids = source.scene_ids()
    w1, c1 = _clock()
    wall["scan"], cpu["scan"] = w1 - w0, c1 - c0
    objects = 0
    for sid in ids:
        w0, c0 = _clock()
        images = load_images(source.read(sid))  # the worker reads the scene again, then its images
        w1, c1 = _clock()
        with Simulator(images.scene, PhysicsConfig()):
            pass
        w2, c2 = _clock()
        wall["images"] += w1 - w0
        cpu["images"] += c1 - c0
        wall["settle"] += w2 - w1
        cpu["settle"] += c2 - c1
        objects += len(images.scene.objects)
    n = len(ids)
    out = {"scenes": n, "objects_per_scene": round(objects / n, 1)}
    for k in wall:
        out[f"{k}_ms"] = round(1000 * wall[k] / n, 2)
        out[f"{k}_cpu_ms"] = round(1000 * cpu[k] / n, 2)
    out["total_ms"] = round(1000 * sum(wall.values()) / n, 2)
    out["total_cpu_ms"] = round(1000 * sum(cpu.values()) / n, 2)
    out["scenes_per_s"] = round(n / sum(wall.values()), 1)
    out["scenes_per_cpu_s"] = round(n / sum(cpu.values()), 1)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--copies", type=int, default=20, help="copies of the real fixture scene")
    ap.add_argument("--procedural", type=int, default=10, help="procedural scenes exported in the SUN RGB-D layout")
    args = ap.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if FIXTURE.is_dir():
            for i in range(args.copies):
                shutil.copytree(FIXTURE, tmp / "real" / "kv1" / "b3dodata" / f"img_0063_{i:03d}")
            results["real_fixture"] = time_root(tmp / "real")
        else:
            print(f"(fixture not found at {FIXTURE}: real-scene figures skipped)")
        if args.procedural > 0:
            from benchmark.data.build import scene_rng
            from benchmark.sources import ProceduralSource

            source = ProceduralSource(scenes=args.procedural)
            for sid in source.scene_ids():
                im = source.load(sid, scene_rng(0, sid).spawn(2)[0])
                export_scene(im.scene, im.rgb, im.depth, tmp / "proc")
            results["procedural_export"] = time_root(tmp / "proc")
    cols = ["scan", "images", "settle", "total"]
    print(f"{'set':<18} {'scenes':>6} {'boxes':>6} " + " ".join(f"{c + ' ms':>16}" for c in cols)
          + f" {'scenes/s':>15}")
    print(f"{'':<18} {'':>6} {'':>6} " + " ".join(f"{'wall / cpu':>16}" for _ in cols) + f" {'wall / cpu':>15}")
    for name, r in results.items():
        cells = " ".join(f"{r[c + '_ms']:>8.1f} /{r[c + '_cpu_ms']:>6.1f}" for c in cols)
        print(f"{name:<18} {r['scenes']:>6} {r['objects_per_scene']:>6} {cells} "
              f"{r['scenes_per_s']:>7} /{r['scenes_per_cpu_s']:>6}")
    print(json.dumps({"bench": "sunrgbd_read_rebuild_settle", **results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
