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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from benchmark import arith
from benchmark.data.format import (FORMAT_VERSION, FREE_LABEL_COLUMNS, LABEL_COLUMNS, OUTCOME_COLUMNS, PUSH_COLUMNS,
                                   dataset_checksum, dataset_id, package_versions, read_shard_metadata, sha256_file,
                                   shard_content_digest, table_content_digest, typed_outcomes, typed_table)
from benchmark.errors import DatasetError
from benchmark.files.atomic import atomic_folder, atomic_path, clean_stale_temporaries, write_bytes, write_json
from benchmark.files.images import write_png
from benchmark.labels.directions import (DEFAULT_STOP_SPEED, DIRECTIONS, NUM_CLASSES, SAMPLE_TICKS, SEQUENCE_LENGTH,
                                         STOP, label_sequence, sequence_length)
from benchmark.labels.forces import ForceConfig, sample_pushes
from benchmark.scenes.categories import PUSHED
from benchmark.scenes.model import SceneImages
from benchmark.sources import SceneSource
from benchmark.scenes.splits import stable_hash
from benchmark.sim.noise import Noise, carry_point, perturb_scene
from benchmark.sim.physics import PhysicsConfig, Simulator, event_conventions, free_space_scene


# Presets of the procedural source: scene counts. ``standard`` is the reference dataset (``make run`` builds it;
# the committed results are keyed to its dataset ID): 96 blocks of 10 scenes, over 10,000 test pushes, so the
# 95 % interval of a 40 % score is about +-1 point. ``tiny`` is one block (every split has scenes) for tests and
# first tries; ``small`` ten blocks.
PRESETS = {"standard": 960, "small": 100, "tiny": 10}
DEFAULT_PRESET = "standard"


@dataclass(frozen=True)
class LabelConfig:
    stop_speed: float = DEFAULT_STOP_SPEED  # m/s; a sampled speed below this is stop
    sample_ticks: tuple[int, ...] = SAMPLE_TICKS  # ticks at whose end the velocity is sampled


# The perception limit of the outcome distributions (docs/dataset.md, "Outcome distributions"): 1 cm of box
# centre, 1.5 deg of yaw, 2.5 % of horizontal size. 1 cm is under the depth noise of a Kinect-class sensor at
# 2-3 m and about 2 pixels at 3 m for the 520 px focal length of SUN RGB-D's cameras.
PERCEPTION_NOISE = Noise(centre_m=0.01, yaw_deg=1.5, size=0.025)


@dataclass(frozen=True)
class OutcomeConfig:
    """The outcome distribution of every push of ``splits``: ``samples`` re-simulations, each in the scene with
    every box perturbed by one draw of ``noise`` (:mod:`benchmark.sim.noise`), the impact point carried along."""

    samples: int = 16  # K re-simulations per push (docs/dataset.md: how K was chosen)
    noise: Noise = PERCEPTION_NOISE
    splits: tuple[str, ...] = ("val", "test")

    def to_dict(self) -> dict:
        return {"samples": self.samples, "noise": self.noise.to_dict(), "splits": list(self.splits)}


@dataclass(frozen=True)
class WriterSettings:
    """How the files are encoded: changes their bytes (the checksum), never their content (the dataset ID), so it
    is not part of the build digest."""

    parquet_compression: str = "snappy"  # snappy | zstd | gzip | none
    parquet_row_group_size: int | None = None
    png_compression: int = 3  # OpenCV's IMWRITE_PNG_COMPRESSION, 0-9


@dataclass
class BuildConfig:
    seed: int = 0
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    forces: ForceConfig = field(default_factory=ForceConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)
    outcomes: OutcomeConfig = field(default_factory=OutcomeConfig)
    writer: WriterSettings = field(default_factory=WriterSettings)  # not in to_dict: encoding, not content
    arithmetic: str = arith.DEFAULT  # benchmark.arith: "numpy" (the format-3 reference) or "fixed" (any CPU alike)

    def __post_init__(self):
        arith.check_mode(self.arithmetic, "BuildConfig.arithmetic")

    def to_dict(self) -> dict:
        out = {
            "seed": self.seed,
            "physics": asdict(self.physics),
            "forces": asdict(self.forces),
            "labels": {"stop_speed": self.labels.stop_speed, "sample_ticks": list(self.labels.sample_ticks)},
            "outcomes": self.outcomes.to_dict(),
        }
        if self.arithmetic != arith.DEFAULT:  # absent for the default: the builds made before it keep their digest
            out["arithmetic"] = self.arithmetic
        return out


def build_config_of(manifest: dict, where) -> BuildConfig:
    """The :class:`BuildConfig` a dataset was built with, read back from its manifest's ``build`` (seed, physics,
    forces, labels, outcomes; the writer settings are encoding, not content, and not recorded). A key missing
    from a section takes today's default. DatasetError naming ``where`` and the field when a section is missing
    or holds a key this version does not know."""
    build = manifest.get("build")
    if not isinstance(build, dict):
        raise DatasetError(f"{where}: field 'build' is missing or not a mapping")

    def section(name: str, make):
        value = build.get(name)
        if not isinstance(value, dict):
            raise DatasetError(f"{where}: field 'build.{name}' is missing or not a mapping")
        try:
            return make(**value)
        except (TypeError, ValueError) as e:
            raise DatasetError(f"{where}: field 'build.{name}' does not fit this version ({e})") from None

    def labels(sample_ticks=SAMPLE_TICKS, **rest):
        return LabelConfig(sample_ticks=tuple(int(t) for t in sample_ticks), **rest)

    def outcomes(noise=None, splits=("val", "test"), **rest):
        return OutcomeConfig(noise=PERCEPTION_NOISE if noise is None else Noise(**noise), splits=tuple(splits), **rest)

    mode = build.get("arithmetic", arith.DEFAULT)
    if mode not in arith.MODES:
        raise DatasetError(f"{where}: field 'build.arithmetic' must be one of {', '.join(arith.MODES)}, got {mode!r}")
    return BuildConfig(seed=int(build.get("seed", 0)), physics=section("physics", PhysicsConfig),
                       forces=section("forces", ForceConfig), labels=section("labels", labels),
                       outcomes=section("outcomes", outcomes), arithmetic=mode)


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
def _push_row(scene, obj, push, box2d, split: str, traj, labels, free_labels, config: BuildConfig) -> dict:
    ev = traj.events
    return {
        "push_id": f"{scene.scene_id}/{obj.id}/{push.point_index}/{push.level}",
        "scene_id": scene.scene_id, "object_id": obj.id, "category": obj.category, "split": split,
        "image_width": scene.camera.width, "image_height": scene.camera.height,
        "box_x0": box2d[0], "box_y0": box2d[1], "box_x1": box2d[2], "box_y1": box2d[3],
        "impact_u": push.pixel[0], "impact_v": push.pixel[1],
        "impact_x": push.point[0], "impact_y": push.point[1], "impact_z": push.point[2],
        "force_x": push.impulse[0], "force_y": push.impulse[1], "force_z": push.impulse[2],
        "azimuth_deg": push.azimuth_deg, "level": push.level, "n_levels": config.forces.levels,
        "point_index": push.point_index,
        **{c: int(v) for c, v in zip(LABEL_COLUMNS, labels)},
        "seq_len": int(sequence_length(labels)), "ticks": traj.ticks, "rested": traj.rested,
        "velocities": traj.sampled_velocities(config.labels.sample_ticks).reshape(-1).tolist(),
        "moved": ev.moved, "displacement_m": ev.displacement_m, "touched_wall": ev.touched_wall,
        "touched_object": bool(ev.touched_objects), "touched_objects": ",".join(str(i) for i in ev.touched_objects),
        "fell": ev.fell, "toppled": ev.toppled, "max_tilt_deg": ev.max_tilt_deg,
        **{c: int(v) for c, v in zip(FREE_LABEL_COLUMNS, free_labels)},
        "scene_decided": bool((np.asarray(labels) != np.asarray(free_labels)).any()),
        "n_outcomes": 0,
    }


def _label_physics(config: BuildConfig) -> PhysicsConfig:
    """The build's physics, stopped at the last sample tick: for a simulation only its label is read from."""
    return replace(config.physics, max_ticks=min(config.physics.max_ticks, max(config.labels.sample_ticks)))


def trajectory_label(traj, config: BuildConfig) -> np.ndarray:
    """The label sequence of a simulated push under the build's quantiser (stop speed, sample ticks)."""
    return label_sequence(traj.sampled_velocities(config.labels.sample_ticks), config.labels.stop_speed)


def outcome_distribution(scene, pushes: list, rng: np.random.Generator, config: BuildConfig) -> list[dict[tuple, int]]:
    """For each ``(object_id, point, impulse)`` of ``pushes``: {label sequence: count} over ``samples``
    re-simulations, each in the scene perturbed by one draw of the noise (all pushes of a draw share it).

    The re-simulations stop at the last sample tick: the label reads nothing later (tests/test_outcomes.py
    checks that this changes no label)."""
    oc = config.outcomes
    physics = _label_physics(config)
    counts: list[dict[tuple, int]] = [{} for _ in pushes]
    for draw in rng.spawn(oc.samples):
        noisy, moved = perturb_scene(scene, draw, oc.noise)
        with Simulator(noisy, physics) as sim:
            for i, (object_id, point, impulse) in enumerate(pushes):
                if object_id in moved:
                    point = carry_point(point, *moved[object_id])
                key = tuple(int(v) for v in trajectory_label(sim.push(object_id, point, impulse), config))
                counts[i][key] = counts[i].get(key, 0) + 1
    return counts


def simulate_scene(images: SceneImages, rng: np.random.Generator, config: BuildConfig, split: str,
                   timings: dict | None = None, outcome_rng: np.random.Generator | None = None):
    """Settle the scene, push every visible movable object of the 50 categories (events recorded), label each
    push in free space, and for the splits of ``config.outcomes`` sample the outcome distributions.

    Returns (rows, trajectories, counts, outcome rows). ``outcome_rng``: the stream of the noise draws (default:
    spawned from ``rng`` after the pushes are drawn). ``timings``, if given, accumulates seconds spent pushing
    (``push_s``), in free space (``free_s``), sampling outcomes (``outcomes_s``) and the number of pushes."""
    scene = images.scene
    rows: list[dict] = []
    trajectories: dict[str, np.ndarray] = {}
    pushed: list[tuple] = []  # (object_id, point, impulse) per row, for the outcome distributions
    counts = {"objects": len(scene.objects), "pushable": 0, "unstable": 0, "invisible": 0, "not_chosen": 0,
              "pushes": 0}
    timings = {} if timings is None else timings
    ys, xs = np.nonzero(images.instances)
    ids = images.instances[ys, xs]
    order = np.argsort(ids, kind="stable")
    ids, pixels = ids[order], np.stack([xs[order], ys[order]], axis=1)
    starts = np.searchsorted(ids, [o.id for o in scene.objects], side="left")
    ends = np.searchsorted(ids, [o.id for o in scene.objects], side="right")
    label_physics = _label_physics(config)  # free-space labels read nothing after the last sample tick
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
            t0 = time.perf_counter()
            trajs = [sim.push(obj.id, push.point, push.impulse, events=True) for push in pushes]
            t1 = time.perf_counter()
            free, offset = free_space_scene(scene, obj.id)
            with Simulator(free, label_physics) as alone:
                free_labels = [trajectory_label(alone.push(obj.id, push.point + offset, push.impulse), config)
                               for push in pushes]
            timings["push_s"] = timings.get("push_s", 0.0) + t1 - t0
            timings["free_s"] = timings.get("free_s", 0.0) + time.perf_counter() - t1
            timings["pushes"] = timings.get("pushes", 0) + len(pushes)
            for push, traj, free_label in zip(pushes, trajs, free_labels):
                label = trajectory_label(traj, config)
                row = _push_row(scene, obj, push, box2d, split, traj, label, free_label, config)
                rows.append(row)
                pushed.append((obj.id, push.point, push.impulse))
                key = row["push_id"].replace("/", ":")
                trajectories[f"{key}:position"] = traj.position.astype(np.float32)
                trajectories[f"{key}:orientation"] = traj.orientation.astype(np.float32)
                trajectories[f"{key}:linear_velocity"] = traj.linear_velocity.astype(np.float32)
                trajectories[f"{key}:angular_velocity"] = traj.angular_velocity.astype(np.float32)
        counts["ignored_overlapping_pairs"] = len(sim.ignored_pairs)
    counts["pushes"] = len(rows)
    outcomes: list[dict] = []
    if rows and split in config.outcomes.splits and config.outcomes.samples > 0:
        t0 = time.perf_counter()
        dists = outcome_distribution(scene, pushed, outcome_rng if outcome_rng is not None else rng.spawn(1)[0],
                                     config)
        timings["outcomes_s"] = timings.get("outcomes_s", 0.0) + time.perf_counter() - t0
        for row, dist in zip(rows, dists):
            row["n_outcomes"] = config.outcomes.samples
            for seq, n in sorted(dist.items(), key=lambda kv: (-kv[1], kv[0])):  # most frequent first
                outcomes.append({"push_id": row["push_id"], **dict(zip(LABEL_COLUMNS, seq)), "count": n})
    return rows, trajectories, counts, outcomes


def build_shard(source: SceneSource, scene_id: str, config: BuildConfig, out: Path, digest: str,
                timings: dict | None = None) -> dict:
    """Make one scene's shard under ``out/scenes/<scene_id>`` atomically; returns its metadata.

    ``timings``, if given, accumulates seconds per phase (speed/bench_data.py reads it).
    """
    import pandas as pd

    rng = scene_rng(config.seed, scene_id)
    load_rng, force_rng, outcome_rng = rng.spawn(3)
    with arith.arithmetic(config.arithmetic):  # the scene, its pictures and its pushes in the build's arithmetic
        t0 = time.perf_counter()
        images = source.load(scene_id, load_rng)
        t1 = time.perf_counter()
        split = source.split_of(scene_id, config.seed)
        rows, trajectories, counts, outcomes = simulate_scene(images, force_rng, config, split, timings, outcome_rng)
        t2 = time.perf_counter()
    writer = config.writer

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
                write_png(tmp / rgb_name, images.rgb, writer.png_compression)
            depth_mm = np.clip(np.round(np.nan_to_num(images.depth) * 1000.0), 0, 65535).astype(np.uint16)
            write_png(tmp / "depth.png", depth_mm, writer.png_compression)
            write_png(tmp / "instances.png", images.instances.astype(np.uint16), writer.png_compression)
            scene.save(tmp / "scene.json")
            table = typed_table(pd.DataFrame(rows, columns=PUSH_COLUMNS))
            _to_parquet(table, tmp / "pushes.parquet", writer)
            _to_parquet(typed_outcomes(pd.DataFrame(outcomes, columns=OUTCOME_COLUMNS)), tmp / "outcomes.parquet",
                        writer)
            np.savez_compressed(tmp / "trajectories.npz", **trajectories)
            files = {p.name: sha256_file(p) for p in sorted(tmp.iterdir())}
            copied = [rgb_name] if images.rgb_bytes is not None else []  # source bytes, not our encoding
            meta = {"scene_id": scene_id, "split": split, "seed": config.seed, "build_digest": digest,
                    "format": FORMAT_VERSION, "pybullet": package_versions().get("pybullet"), "counts": counts,
                    "files": files, "copied": copied,
                    # what the shard says, read back from the files written (benchmark.data.format)
                    "content_sha256": shard_content_digest(tmp, tuple(copied))}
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


def _to_parquet(table, path: Path, writer: WriterSettings) -> None:
    compression = None if writer.parquet_compression == "none" else writer.parquet_compression
    table.to_parquet(path, index=False, compression=compression, row_group_size=writer.parquet_row_group_size)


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
                  workers: int = 1, progress: bool = True, shards=None) -> dict:
    """Build (or resume) a dataset; returns the manifest.

    The scenes left to build run in ``workers`` processes here, or, with ``shards``, through that executor:
    ``shards(source, config, out, digest, scene_ids)`` yields each built scene's metadata as it completes, every
    scene built by :func:`build_shard` (``benchmark.engines.ray_engine.build_shards`` runs them as Ray tasks;
    ``workers`` is then ignored)."""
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
    here = package_versions().get("pybullet")
    for sid in ids:
        meta = read_shard_metadata(scenes_dir / sid)
        if meta is not None and meta.get("build_digest") == digest:
            if meta.get("pybullet") != here:  # its pushes were simulated by another Bullet: not mixed in
                raise DatasetError(f"{scenes_dir / sid / 'metadata.json'}: field 'pybullet' is "
                                   f"{meta.get('pybullet')!r}, this environment has pybullet {here!r}: a resumed "
                                   "build would mix two simulators' labels; install that version (constraints.txt) "
                                   "or choose another --out")
            done[sid] = meta
        elif (scenes_dir / sid).exists():
            raise DatasetError(f"{scenes_dir / sid}: shard of another build (field 'build_digest'); choose another --out")
        else:
            todo.append(sid)

    bar = progress_bar(len(ids), len(done), "scenes", progress)
    if shards is not None:
        for meta in shards(source, config, out, digest, todo):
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
            started = {w.pid for w in pool._pool}  # noqa: SLF001 - the workers; the pool never recycles one
            results = pool.imap_unordered(_run_one, todo, chunksize=1)
            for _ in todo:
                meta = _next_shard(results, pool, started, out)
                done[meta["scene_id"]] = meta
                bar.update()
    bar.close()
    return gather(source, out, config, digest, [done[sid] for sid in ids])


def _next_shard(results, pool, started: set[int], out: Path) -> dict:
    """The next shard's metadata from the pool's ``imap_unordered``; a DatasetError as soon as a worker has died
    (killed for memory, say): ``multiprocessing.Pool`` replaces a dead worker and loses its scene, so waiting on
    would wait forever. The shards written so far stay, and the same command resumes from them."""
    import multiprocessing as mp

    while True:
        try:
            return results.next(timeout=1.0)
        except mp.TimeoutError:
            if {w.pid for w in pool._pool} != started:  # noqa: SLF001 - a replaced worker is a dead one
                raise DatasetError(f"{out}: a build worker died before finishing its scene (killed by the system: out "
                                   "of memory?); the scenes built so far are kept: run the same command again to "
                                   "resume, or with --workers 1") from None


def gather(source: SceneSource, out: Path, config: BuildConfig, digest: str, metas: list[dict]) -> dict:
    """Concatenate the shards' tables in scene order, then write the manifest (last)."""
    import pandas as pd

    def concat(name: str, columns, typed):
        tables = [pd.read_parquet(out / "scenes" / m["scene_id"] / name) for m in metas]
        tables = [t for t in tables if len(t)] or [typed(pd.DataFrame(columns=columns))]
        return pd.concat(tables, ignore_index=True)

    table = concat("pushes.parquet", PUSH_COLUMNS, typed_table)
    outcomes = concat("outcomes.parquet", OUTCOME_COLUMNS, typed_outcomes)
    clean_stale_temporaries(out)
    for name, frame in (("pushes.parquet", table), ("outcomes.parquet", outcomes)):
        with atomic_path(out / name) as tmp:
            _to_parquet(frame, tmp, config.writer)
    table_sha256, outcomes_sha256 = sha256_file(out / "pushes.parquet"), sha256_file(out / "outcomes.parquet")
    checksum = dataset_checksum([(m["scene_id"], m["files"]) for m in metas], table_sha256, outcomes_sha256)
    table_content = table_content_digest(table)
    outcomes_content = table_content_digest(outcomes, OUTCOME_COLUMNS)
    identity = dataset_id([(m["scene_id"], m["content_sha256"]) for m in metas], table_content, outcomes_content)

    totals: dict[str, int] = {}
    for m in metas:
        for k, v in m["counts"].items():
            totals[k] = totals.get(k, 0) + v
    params = source.params()
    manifest = {
        "format_version": FORMAT_VERSION,
        "dataset_id": identity,  # what the dataset says (benchmark.data.format): the name every result uses
        "source": source.name,
        "source_params": params,
        "seed": config.seed,
        "build": config.to_dict(),
        "build_digest": digest,
        "labels": {
            "num_classes": NUM_CLASSES,
            "stop_class": STOP,
            "sequence_length": SEQUENCE_LENGTH,
            "directions": DIRECTIONS.round(12).tolist(),
            "convention": "benchmark/labels/directions.py: 0-7 horizontal azimuth 0..315 (0 = +x, 90 = +y away from camera, "
                          "CCW from above), 8-15 same azimuths 45 deg below horizontal, 16 down, 17 stop; largest "
                          "cosine; speed < stop_speed -> stop; ends at first stop; padded with stop",
            "stop_speed": config.labels.stop_speed,
            "sample_ticks": list(config.labels.sample_ticks),
        },
        "conventions": {
            "world_frame": "SUN RGB-D upright camera frame, metres: x right, y forward, z up",
            "tick_seconds": config.physics.dt,
            "impulse": "applied before tick 1 as an instantaneous momentum change at the impact point",
            "force_image": "Gaussian sigma 5 px at source resolution at the impact pixel; hue = azimuth, "
                           "saturation = 0.2 + 0.8 * clip(log(|J| / 0.04 N s) / log(3.6 / 0.04), 0, 1), value = blob",
            "split": (f"blocks of {sum(params['split_block'].values())} consecutive scenes holding "
                      f"{params['split_block']} each, the first three one of each split, in a seeded order "
                      "(benchmark.scenes.splits.block_pattern)" if "split_block" in params
                      else params.get("split_rule", "")),
            "walls": "slabs behind each layout segment, inside = the floor polygon side; convex corners closed, "
                     "reflex corners open (the same rule for physics, rendering and the SUN RGB-D support policy)",
            "depth_png": "uint16 millimetres, 0 = invalid",
            "events": event_conventions(),
            "outcomes": (f"{config.outcomes.samples} re-simulations of every {'/'.join(config.outcomes.splits)} "
                         f"push, each in the scene with every box perturbed by N(0, {config.outcomes.noise.centre_m}"
                         f" m) per horizontal axis of its centre, N(0, {config.outcomes.noise.yaw_deg} deg) of "
                         f"yaw, x (1 + N(0, {config.outcomes.noise.size})) of horizontal size; one noise draw per "
                         "re-simulation shared by the scene's pushes; simulated to the last sample tick"),
            "dataset_id": "sha256 of the content: scene JSON, decoded pixels (bytes of copied source images), "
                          "table values, trajectory arrays (benchmark.data.format.dataset_id)",
        },
        "package_versions": package_versions(),
        "counts": {
            "scenes": len(metas),
            "pushes": int(len(table)),
            "pushes_by_split": {k: int(v) for k, v in table["split"].value_counts().sort_index().items()},
            "scenes_by_split": _count([m["split"] for m in metas]),
            "outcome_rows": int(len(outcomes)),
            **{k: int(v) for k, v in sorted(totals.items())},
        },
        "scene_ids": [m["scene_id"] for m in metas],  # the shards in checksum order (benchmark.data.verify)
        "table_sha256": table_sha256,
        "outcomes_sha256": outcomes_sha256,
        "table_content_sha256": table_content,  # the same labels under any writer's version
        "outcomes_content_sha256": outcomes_content,
        "checksum": checksum,  # the files' bytes: the integrity check of benchmark.data.verify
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


