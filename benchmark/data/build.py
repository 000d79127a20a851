"""The dataset builder: one worker simulates one scene into one shard; the builder fans out and gathers.

The folder layout and the readers are in :mod:`benchmark.data.format`. A shard is written into a temporary
folder and renamed into place (``benchmark.files.atomic.atomic_folder``), so a shard folder either is complete
or does not exist; a killed build re-run skips complete shards and gives exactly the uninterrupted result.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from benchmark.data.format import (FORMAT_VERSION, LABEL_COLUMNS, PUSH_COLUMNS, dataset_checksum, package_versions,
                                   read_shard_metadata, sha256_file, table_content_digest, typed_table)
from benchmark.errors import DatasetError
from benchmark.files.atomic import atomic_folder, atomic_path, clean_stale_temporaries, write_bytes, write_json
from benchmark.files.images import write_png
from benchmark.labels.directions import DEFAULT_STOP_SPEED, DIRECTIONS, NUM_CLASSES, SAMPLE_TICKS, SEQUENCE_LENGTH, STOP
from benchmark.labels.forces import ForceConfig
from benchmark.scenes.model import SceneImages
from benchmark.sources import SceneSource
from benchmark.scenes.splits import stable_hash
from benchmark.sim.physics import PhysicsConfig


@dataclass(frozen=True)
class LabelConfig:
    stop_speed: float = DEFAULT_STOP_SPEED  # m/s; a sampled speed below this is stop
    sample_ticks: tuple[int, ...] = SAMPLE_TICKS  # ticks at whose end the velocity is sampled


@dataclass
class BuildConfig:
    seed: int = 0
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    forces: ForceConfig = field(default_factory=ForceConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)

    def to_dict(self) -> dict:
        return {
            "seed": self.seed,
            "physics": asdict(self.physics),
            "forces": asdict(self.forces),
            "labels": {"stop_speed": self.labels.stop_speed, "sample_ticks": list(self.labels.sample_ticks)},
        }


def build_digest(source: SceneSource, config: BuildConfig) -> str:
    """Digest of everything that determines a shard's content (not the scene count)."""
    params = dict(source.params())
    params.pop("scenes", None)
    blob = json.dumps({"format": FORMAT_VERSION, "source": source.name, "params": params, "build": config.to_dict()},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def scene_rng(seed: int, scene_id: str) -> np.random.Generator:
    """The one random stream of a scene: a pure function of the dataset seed and the scene id."""
    return np.random.default_rng(np.random.SeedSequence([seed, stable_hash(scene_id)]))


# ---- one worker: one scene -> one shard ------------------------------------------------------------------
def simulate_scene(images: SceneImages, rng: np.random.Generator, config: BuildConfig, split: str,
                   timings: dict | None = None) -> tuple[list[dict], dict, dict]:
    """Settle the scene, push every visible movable object of the 50 categories; rows, trajectories, counts.

    ``timings``, if given, accumulates seconds spent pushing (``push_s``) and the number of pushes.
    """
    from benchmark.scenes.categories import PUSHED
    from benchmark.labels.directions import label_sequence, sequence_length
    from benchmark.labels.forces import sample_pushes
    from benchmark.sim.physics import Simulator

    scene = images.scene
    rows: list[dict] = []
    trajectories: dict[str, np.ndarray] = {}
    counts = {"objects": len(scene.objects), "pushable": 0, "unstable": 0, "invisible": 0, "not_chosen": 0,
              "pushes": 0}
    ys, xs = np.nonzero(images.instances)
    ids = images.instances[ys, xs]
    order = np.argsort(ids, kind="stable")
    ids, pixels = ids[order], np.stack([xs[order], ys[order]], axis=1)
    starts = np.searchsorted(ids, [o.id for o in scene.objects], side="left")
    ends = np.searchsorted(ids, [o.id for o in scene.objects], side="right")
    with Simulator(scene, config.physics) as sim:
        candidates = []
        for obj, s, e in zip(scene.objects, starts, ends):
            if obj.category not in PUSHED or obj.immovable:
                continue
            counts["pushable"] += 1
            if obj.id in sim.unstable:
                counts["unstable"] += 1
            elif e - s < config.forces.min_visible_pixels:
                counts["invisible"] += 1
            else:
                candidates.append((obj, pixels[s:e]))
        if len(candidates) > config.forces.objects_per_scene:
            keep = np.sort(rng.choice(len(candidates), config.forces.objects_per_scene, replace=False))
            counts["not_chosen"] = len(candidates) - len(keep)
            candidates = [candidates[i] for i in keep]
        for obj, visible in candidates:
            pushes = sample_pushes(obj.id, obj.box, scene.camera, visible, rng, config.forces)
            if not pushes:
                counts["invisible"] += 1
                continue
            # The 2D box: annotated (SUN RGB-D), else the tight box of the visible pixels (x1, y1 exclusive).
            box2d = obj.box2d if obj.box2d is not None else np.r_[visible.min(axis=0), visible.max(axis=0) + 1]
            for push in pushes:
                t0 = time.perf_counter()
                traj = sim.push(obj.id, push.point, push.impulse)
                if timings is not None:
                    timings["push_s"] = timings.get("push_s", 0.0) + time.perf_counter() - t0
                    timings["pushes"] = timings.get("pushes", 0) + 1
                velocities = traj.sampled_velocities(config.labels.sample_ticks)
                labels = label_sequence(velocities, config.labels.stop_speed)
                push_id = f"{scene.scene_id}/{obj.id}/{push.point_index}/{push.level}"
                rows.append({
                    "push_id": push_id, "scene_id": scene.scene_id, "object_id": obj.id,
                    "category": obj.category, "split": split,
                    "image_width": scene.camera.width, "image_height": scene.camera.height,
                    "box_x0": box2d[0], "box_y0": box2d[1], "box_x1": box2d[2], "box_y1": box2d[3],
                    "impact_u": push.pixel[0], "impact_v": push.pixel[1],
                    "impact_x": push.point[0], "impact_y": push.point[1], "impact_z": push.point[2],
                    "force_x": push.impulse[0], "force_y": push.impulse[1], "force_z": push.impulse[2],
                    "azimuth_deg": push.azimuth_deg, "level": push.level, "n_levels": config.forces.levels,
                    "point_index": push.point_index,
                    **{c: int(v) for c, v in zip(LABEL_COLUMNS, labels)},
                    "seq_len": int(sequence_length(labels)), "ticks": traj.ticks, "rested": traj.rested,
                    "velocities": velocities.reshape(-1).tolist(),
                })
                key = push_id.replace("/", ":")
                trajectories[f"{key}:position"] = traj.position.astype(np.float32)
                trajectories[f"{key}:orientation"] = traj.orientation.astype(np.float32)
                trajectories[f"{key}:linear_velocity"] = traj.linear_velocity.astype(np.float32)
                trajectories[f"{key}:angular_velocity"] = traj.angular_velocity.astype(np.float32)
        counts["ignored_overlapping_pairs"] = len(sim.ignored_pairs)
    counts["pushes"] = len(rows)
    return rows, trajectories, counts


def build_shard(source: SceneSource, scene_id: str, config: BuildConfig, out: Path, digest: str,
                timings: dict | None = None) -> dict:
    """Make one scene's shard under ``out/scenes/<scene_id>`` atomically; returns its metadata.

    ``timings``, if given, accumulates seconds per phase (speed/bench_data.py reads it).
    """
    import pandas as pd

    rng = scene_rng(config.seed, scene_id)
    load_rng, force_rng = rng.spawn(2)
    t0 = time.perf_counter()
    images = source.load(scene_id, load_rng)
    t1 = time.perf_counter()
    split = source.split_of(scene_id, config.seed)
    rows, trajectories, counts = simulate_scene(images, force_rng, config, split, timings)
    t2 = time.perf_counter()

    final = out / "scenes" / scene_id
    scene = images.scene
    rgb_name = "rgb" + images.rgb_suffix
    scene.rgb, scene.depth = rgb_name, "depth.png"
    for r in rows:
        r["rgb_path"] = f"scenes/{scene_id}/{rgb_name}"
        r["depth_path"] = f"scenes/{scene_id}/depth.png"
    try:
        with atomic_folder(final) as tmp:
            if images.rgb_bytes is not None:
                write_bytes(tmp / rgb_name, images.rgb_bytes)
            else:
                write_png(tmp / rgb_name, images.rgb)
            depth_mm = np.clip(np.round(np.nan_to_num(images.depth) * 1000.0), 0, 65535).astype(np.uint16)
            write_png(tmp / "depth.png", depth_mm)
            write_png(tmp / "instances.png", images.instances.astype(np.uint16))
            scene.save(tmp / "scene.json")
            table = typed_table(pd.DataFrame(rows, columns=PUSH_COLUMNS))
            table.to_parquet(tmp / "pushes.parquet", index=False)
            np.savez_compressed(tmp / "trajectories.npz", **trajectories)
            files = {p.name: sha256_file(p) for p in sorted(tmp.iterdir())}
            meta = {"scene_id": scene_id, "split": split, "seed": config.seed, "build_digest": digest,
                    "format": FORMAT_VERSION, "counts": counts, "files": files}
            write_json(tmp / "metadata.json", meta)
    except FileExistsError:  # a concurrent or earlier identical shard: keep the one in place
        meta = read_shard_metadata(final)
        if meta is None or meta.get("build_digest") != digest:
            raise DatasetError(f"{final}: an incomplete shard or one of another build is in the way; "
                               "choose another --out") from None
    if timings is not None:
        for key, seconds in (("load_s", t1 - t0), ("simulate_s", t2 - t1), ("write_s", time.perf_counter() - t2)):
            timings[key] = timings.get(key, 0.0) + seconds
        timings["scenes"] = timings.get("scenes", 0) + 1
    return meta


# ---- the builder: fan out, resume, gather ------------------------------------------------------------------
_WORKER: dict = {}


def _init_worker(source, config, out, digest):
    _WORKER.update(source=source, config=config, out=out, digest=digest)


def _run_one(scene_id: str) -> dict:
    w = _WORKER
    return build_shard(w["source"], scene_id, w["config"], w["out"], w["digest"])


class _LineProgress:
    """Progress for a log (stderr not a terminal): one line each time another ``step`` percent is done."""

    def __init__(self, total: int, initial: int, desc: str, step: float = 5.0):
        self.total, self.n, self.desc, self.step = total, initial, desc, step
        self.t0 = time.perf_counter()
        self.next = (int(100.0 * initial / total / step) + 1) * step if total else 100.0

    def update(self, n: int = 1) -> None:
        self.n += n
        percent = 100.0 * self.n / self.total if self.total else 100.0
        if percent >= self.next or self.n == self.total:
            print(f"{self.desc}: {self.n}/{self.total} ({percent:.0f}%) after {time.perf_counter() - self.t0:.0f} s",
                  file=sys.stderr, flush=True)
            while self.next <= percent:
                self.next += self.step

    def close(self) -> None:
        pass


def progress_bar(total: int, initial: int, desc: str, enabled: bool = True):
    """A tqdm bar on a terminal; on a log (stderr redirected) a line every 5 percent; nothing if disabled."""
    if enabled and not sys.stderr.isatty():
        return _LineProgress(total, initial, desc)
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="scene", disable=not enabled, file=sys.stderr)


def check_output_folder(out: Path, digest: str) -> None:
    """Refuse to build into a folder that holds a dataset of another format version or other parameters."""
    manifest = out / "manifest.json"
    if manifest.exists():
        try:
            m = json.loads(manifest.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise DatasetError(f"{manifest}: unreadable manifest ({e}); choose another --out") from None
        if m.get("format_version") != FORMAT_VERSION:
            raise DatasetError(
                f"{manifest}: field 'format_version' is {m.get('format_version')!r}, this version writes "
                f"{FORMAT_VERSION!r}; choose another --out or delete the old dataset")
        if m.get("build_digest") != digest:
            raise DatasetError(
                f"{manifest}: field 'build_digest' is {m.get('build_digest')!r}: the folder holds a dataset built "
                f"with other parameters ({digest!r} now); choose another --out")
    elif out.exists() and any(p for p in out.iterdir() if p.name != "scenes"):
        raise DatasetError(f"{out}: folder is not empty and holds no dataset manifest; choose another --out")


def build_dataset(source: SceneSource, out: str | os.PathLike, config: BuildConfig = BuildConfig(),
                  workers: int = 1, progress: bool = True, engine: str = "local", ray_address: str | None = None) -> dict:
    """Build (or resume) a dataset; returns the manifest.

    ``engine``: ``local`` (``workers`` processes here) or ``ray`` (each scene a Ray task running the same
    ``build_shard``, on the Ray instance at ``ray_address``; ``workers`` is ignored: Ray's CPUs decide)."""
    out = Path(out)
    thickness = getattr(source, "wall_thickness", config.physics.wall_thickness)
    if thickness != config.physics.wall_thickness:  # the SUN RGB-D support policy must see the simulator's walls
        raise DatasetError(f"source {source.name!r}: wall_thickness {thickness} differs from the build's "
                           f"physics.wall_thickness {config.physics.wall_thickness}; make the source with the latter")
    digest = build_digest(source, config)
    check_output_folder(out, digest)
    scenes_dir = out / "scenes"
    scenes_dir.mkdir(parents=True, exist_ok=True)
    clean_stale_temporaries(scenes_dir)  # left by a killed build: never read as valid

    ids = source.scene_ids()
    done: dict[str, dict] = {}
    todo = []
    for sid in ids:
        meta = read_shard_metadata(scenes_dir / sid)
        if meta is not None and meta.get("build_digest") == digest:
            done[sid] = meta
        elif (scenes_dir / sid).exists():
            raise DatasetError(f"{scenes_dir / sid}: shard of another build (field 'build_digest'); choose another --out")
        else:
            todo.append(sid)

    bar = progress_bar(len(ids), len(done), "scenes", progress)
    if engine == "ray":
        from benchmark.engines.ray_engine import build_shards

        for meta in build_shards(source, config, out, digest, todo, address=ray_address):
            done[meta["scene_id"]] = meta
            bar.update()
    elif workers <= 1 or len(todo) <= 1:
        _init_worker(source, config, out, digest)
        for sid in todo:
            done[sid] = _run_one(sid)
            bar.update()
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # pybullet clients and fork do not mix
        with ctx.Pool(workers, initializer=_init_worker, initargs=(source, config, out, digest)) as pool:
            for meta in pool.imap_unordered(_run_one, todo, chunksize=1):
                done[meta["scene_id"]] = meta
                bar.update()
    bar.close()
    return gather(source, out, config, digest, [done[sid] for sid in ids])


def gather(source: SceneSource, out: Path, config: BuildConfig, digest: str, metas: list[dict]) -> dict:
    """Concatenate the shards' tables in scene order, then write the manifest (last)."""
    import pandas as pd

    tables = [pd.read_parquet(out / "scenes" / m["scene_id"] / "pushes.parquet") for m in metas]
    table = pd.concat(tables, ignore_index=True) if tables else typed_table(pd.DataFrame(columns=PUSH_COLUMNS))
    clean_stale_temporaries(out)
    with atomic_path(out / "pushes.parquet") as tmp:
        table.to_parquet(tmp, index=False)
    table_sha256 = sha256_file(out / "pushes.parquet")
    checksum = dataset_checksum([(m["scene_id"], m["files"]) for m in metas], table_sha256)

    totals: dict[str, int] = {}
    for m in metas:
        for k, v in m["counts"].items():
            totals[k] = totals.get(k, 0) + v
    manifest = {
        "format_version": FORMAT_VERSION,
        "source": source.name,
        "source_params": source.params(),
        "seed": config.seed,
        "build": config.to_dict(),
        "build_digest": digest,
        "labels": {
            "num_classes": NUM_CLASSES,
            "stop_class": STOP,
            "sequence_length": SEQUENCE_LENGTH,
            "directions": DIRECTIONS.round(12).tolist(),
            "convention": "REFERENCE.md: 0-7 horizontal azimuth 0..315 (0 = +x, 90 = +y away from camera, CCW from "
                          "above), 8-15 same azimuths 45 deg below horizontal, 16 down, 17 stop; largest cosine; "
                          "speed < stop_speed -> stop; ends at first stop; padded with stop",
            "stop_speed": config.labels.stop_speed,
            "sample_ticks": list(config.labels.sample_ticks),
        },
        "conventions": {
            "world_frame": "SUN RGB-D upright camera frame, metres: x right, y forward, z up",
            "tick_seconds": config.physics.dt,
            "impulse": "applied before tick 1 as an instantaneous momentum change at the impact point",
            "force_image": "Gaussian sigma 5 px at source resolution at the impact pixel; hue = azimuth, "
                           "saturation = 0.2 + 0.8 * clip(log(|J| / 0.04 N s) / log(3.6 / 0.04), 0, 1), value = blob",
            "split": (f"hash of (seed, scene_id) in shares {source.params().get('split_shares')}"
                      if source.name != "sunrgbd" else source.params().get("split_rule", "")),
            "walls": "slabs behind each layout segment, inside = the floor polygon side; convex corners closed, "
                     "reflex corners open (the same rule for physics, rendering and the SUN RGB-D support policy)",
            "depth_png": "uint16 millimetres, 0 = invalid",
        },
        "package_versions": package_versions(),
        "counts": {
            "scenes": len(metas),
            "pushes": int(len(table)),
            "pushes_by_split": {k: int(v) for k, v in table["split"].value_counts().sort_index().items()},
            "scenes_by_split": _count([m["split"] for m in metas]),
            **{k: int(v) for k, v in sorted(totals.items())},
        },
        "scene_ids": [m["scene_id"] for m in metas],  # the shards in checksum order (benchmark.data.verify)
        "table_sha256": table_sha256,
        "table_content_sha256": table_content_digest(table),  # the same labels under any writer's version
        "checksum": checksum,
    }
    if hasattr(source, "report"):
        manifest["build_report"] = source.report()
    write_json(out / "manifest.json", manifest)
    return manifest


def _count(values) -> dict:
    out: dict = {}
    for v in values:
        out[v] = out.get(v, 0) + 1
    return dict(sorted(out.items()))


