"""Data-generation speed: simulation and rendering against raw pybullet, and a default build.

    .venv/bin/python speed/bench_data.py [--scenes 200] [--workers 2] [--sim-scenes 6] [--out bench_out]

* simulation: pushes per second of ``Simulator.push`` (restore the settled state, apply the impulse, step until
  rest keeping the whole trajectory) against raw pybullet doing the same ticks on the same bodies with no
  bookkeeping (restoreState, resetBaseVelocity, stepSimulation x the same number of ticks). Target: <= 30%.
* rendering: ``Renderer.render`` (load bodies, render, decode RGB / metric depth / instance ids, unload) against
  the bare ``getCameraImage`` call on the same bodies. Target: <= 10%.
* phases: the builder's worker timed phase by phase in one process (generate + render, rebuild + settle,
  pushes, writing), giving a per-scene and a per-push cost; the paper-scale build (10k scenes, 65k pushes) is
  extrapolated from them over ``--workers`` processes (target: < 20 min on 2 cores).
* build: wall time of a ``--scenes`` default build with ``--workers`` processes (target: 200 scenes < 2 min on
  2 cores).

Ratios, not absolute times, are the result: the baseline is measured in the same run, interleaved.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmark.data.build import BuildConfig, build_dataset, scene_rng  # noqa: E402
from benchmark.data.format import package_versions  # noqa: E402
from benchmark.sources import ProceduralSource  # noqa: E402


def scene_pushes(sid: str, config: BuildConfig):
    """The scene, its images and the exact pushes the builder makes for it."""
    from benchmark.scenes.categories import PUSHED
    from benchmark.labels.forces import sample_pushes

    source = ProceduralSource(scenes=1)
    load_rng, force_rng = scene_rng(config.seed, sid).spawn(2)
    images = source.load(sid, load_rng)
    scene = images.scene
    pushes = []
    for obj in scene.objects:
        if obj.category in PUSHED and not obj.immovable:
            ys, xs = np.nonzero(images.instances == obj.id)
            pushes += sample_pushes(obj.id, obj.box, scene.camera, np.stack([xs, ys], 1), force_rng, config.forces)
    return source, scene, pushes[:30]


def bench_simulation(n_scenes: int, rounds: int, config: BuildConfig) -> dict:
    from benchmark.sim.physics import Simulator

    ours_t, raw_t, n_push, n_ticks = 0.0, 0.0, 0, 0
    for i in range(n_scenes):
        _, scene, pushes = scene_pushes(f"proc-{i:06d}", config)
        with Simulator(scene, config.physics) as sim:
            p, cid = sim.p, sim.client
            ticks = [sim.push(q.object_id, q.point, q.impulse).ticks for q in pushes]  # warm-up, tick counts
            starts = []  # the velocities right after each impulse, from the settled state
            for q in pushes:
                p.restoreState(sim._state, physicsClientId=cid)
                starts.append(sim.velocities_after_impulse(sim.body_of[q.object_id], np.asarray(q.point),
                                                           np.asarray(q.impulse)))
            best_ours, best_raw = np.inf, np.inf
            for _ in range(rounds):  # interleaved: both see the same machine load
                t = time.perf_counter()
                for q in pushes:
                    sim.push(q.object_id, q.point, q.impulse)
                best_ours = min(best_ours, time.perf_counter() - t)
                t = time.perf_counter()
                for q, n, (lin, ang) in zip(pushes, ticks, starts):
                    p.restoreState(sim._state, physicsClientId=cid)
                    p.resetBaseVelocity(sim.body_of[q.object_id], lin, ang, physicsClientId=cid)
                    for _ in range(n):
                        p.stepSimulation(physicsClientId=cid)
                best_raw = min(best_raw, time.perf_counter() - t)
        ours_t += best_ours
        raw_t += best_raw
        n_push += len(pushes)
        n_ticks += sum(ticks)
    return {"pushes": n_push, "mean_ticks": n_ticks / max(n_push, 1), "ours_pushes_per_s": n_push / ours_t,
            "raw_pushes_per_s": n_push / raw_t, "seconds_per_push": ours_t / n_push, "overhead": ours_t / raw_t - 1.0}


def bench_render(n_scenes: int, rounds: int) -> dict:
    from benchmark.scenes.procedural import ProceduralConfig, generate_scene
    from benchmark.sim.render import Renderer

    ours_t, raw_t = 0.0, 0.0
    with Renderer() as renderer:
        for i in range(n_scenes):
            scene = generate_scene(f"proc-{i:06d}", np.random.default_rng(i), ProceduralConfig())
            renderer.render(scene, np.random.default_rng(0))  # warm-up
            best_ours, best_raw = np.inf, np.inf
            for _ in range(rounds):
                t = time.perf_counter()
                renderer.render(scene, np.random.default_rng(0))
                best_ours = min(best_ours, time.perf_counter() - t)
                best_raw = min(best_raw, renderer.raw_render_time(scene, np.random.default_rng(0), repeats=1))
            ours_t += best_ours
            raw_t += best_raw
    return {"images": n_scenes, "ours_images_per_s": n_scenes / ours_t, "raw_images_per_s": n_scenes / raw_t,
            "overhead": ours_t / raw_t - 1.0}


def bench_phases(n_scenes: int, config: BuildConfig) -> dict:
    """Per-phase seconds of the builder's own worker code, one process: per scene and per push."""
    from benchmark.data.build import build_digest, build_shard

    source = ProceduralSource(scenes=n_scenes)
    out = Path(tempfile.mkdtemp(prefix="forscene-phases-"))
    timings: dict = {}
    try:
        (out / "scenes").mkdir()
        digest = build_digest(source, config)
        build_shard(source, source.scene_ids()[0], config, out, digest)  # warm-up (renderer, textures)
        for sid in source.scene_ids()[1:]:
            build_shard(source, sid, config, out, digest, timings)
    finally:
        shutil.rmtree(out, ignore_errors=True)
    scenes, pushes = timings["scenes"], timings["pushes"]
    fixed = (timings["load_s"] + timings["simulate_s"] - timings["push_s"] + timings["write_s"]) / scenes
    return {"scenes": scenes, "pushes": pushes, "load_s_per_scene": timings["load_s"] / scenes,
            "settle_and_bookkeeping_s_per_scene": (timings["simulate_s"] - timings["push_s"]) / scenes,
            "write_s_per_scene": timings["write_s"] / scenes, "fixed_s_per_scene": fixed,
            "s_per_push": timings["push_s"] / pushes}


def bench_build(scenes: int, workers: int) -> dict:
    out = Path(tempfile.mkdtemp(prefix="forscene-bench-"))
    try:
        t = time.perf_counter()
        manifest = build_dataset(ProceduralSource(scenes=scenes), out / "ds", BuildConfig(seed=0), workers=workers,
                                 progress=False)
        wall = time.perf_counter() - t
    finally:
        shutil.rmtree(out, ignore_errors=True)
    pushes = manifest["counts"]["pushes"]
    return {"scenes": scenes, "workers": workers, "pushes": pushes, "wall_s": wall, "scenes_per_s": scenes / wall}


def bench_generate(n: int = 50) -> dict:
    """Procedural scene generation alone (no rendering): seconds per scene (moved here from tests/)."""
    from benchmark.scenes.procedural import generate_scene

    generate_scene("warm", np.random.default_rng(0))
    t = time.perf_counter()
    for i in range(n):
        generate_scene(f"t{i}", np.random.default_rng(i))
    return {"scenes": n, "s_per_scene": (time.perf_counter() - t) / n}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sim-scenes", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--phase-scenes", type=int, default=11, help="scenes timed phase by phase (first is warm-up)")
    ap.add_argument("--out", default="bench_out")
    args = ap.parse_args()
    config = BuildConfig(seed=0)
    gen = bench_generate()
    print(f"generation: {gen['s_per_scene'] * 1000:.1f} ms per procedural scene (target < 10 ms)")
    sim = bench_simulation(args.sim_scenes, args.rounds, config)
    print(f"simulation: {sim['ours_pushes_per_s']:.1f} pushes/s per worker vs raw pybullet "
          f"{sim['raw_pushes_per_s']:.1f} (overhead {sim['overhead']:+.1%}, target <= +30%; "
          f"{sim['mean_ticks']:.1f} ticks per push)")
    ren = bench_render(args.sim_scenes, args.rounds)
    print(f"rendering:  {ren['ours_images_per_s']:.1f} images/s vs raw getCameraImage {ren['raw_images_per_s']:.1f} "
          f"(overhead {ren['overhead']:+.1%}, target <= +10%)")
    phases = bench_phases(args.phase_scenes, config)
    paper_min = (10_000 * phases["fixed_s_per_scene"] + 65_000 * phases["s_per_push"]) / args.workers / 60.0
    print(f"phases:     per scene {phases['fixed_s_per_scene'] * 1000:.0f} ms (generate + render "
          f"{phases['load_s_per_scene'] * 1000:.0f}, rebuild + settle {phases['settle_and_bookkeeping_s_per_scene'] * 1000:.0f}, "
          f"write {phases['write_s_per_scene'] * 1000:.0f}), per push {phases['s_per_push'] * 1000:.1f} ms "
          f"-> paper scale (10k scenes, 65k pushes) on {args.workers} workers: {paper_min:.1f} min (target < 20 min)")
    build = bench_build(args.scenes, args.workers)
    print(f"build:      {build['scenes']} scenes ({build['pushes']} pushes) in {build['wall_s']:.1f} s with "
          f"{build['workers']} workers (target < 120 s)")
    phases["paper_scale_minutes"] = paper_min
    result = {"generation": gen, "simulation": sim, "rendering": ren, "phases": phases, "build": build, "versions": package_versions()}
    out = Path(args.out)
    out.mkdir(exist_ok=True)
    (out / "bench_data.json").write_text(json.dumps(result, indent=1))
    print(json.dumps({"sim_overhead": round(sim["overhead"], 3), "render_overhead": round(ren["overhead"], 3),
                      "build_s": round(build["wall_s"], 1), "paper_scale_min": round(paper_min, 1)}))


if __name__ == "__main__":
    main()
