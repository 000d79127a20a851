"""Sub-commands ``data build | info | show | export-sunrgbd`` and ``simulate`` (wired by ``benchmark.cli.app``).

Import-light: the stages they drive (pybullet, the builder, the renderer) are imported inside the commands.
"""

from __future__ import annotations

import json
import sys

from benchmark.cli import sunrgbd as cli_sunrgbd
from benchmark.cli.args import add_quiet, parse_vector
from benchmark.errors import UserError
from benchmark.files.atomic import check_output_folder


def check_png_out(path, option: str) -> None:
    """UserError unless ``path`` names a PNG (``.png``) in a folder that is (or can be made) writable."""
    from pathlib import Path

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise UserError(f"{option} {path}: the drawing is a PNG image; name the file *.png")
    if path.is_dir():
        raise UserError(f"{option} {path}: is a folder; name the PNG file to write")
    check_output_folder(path.parent, option)


def cmd_data_build(args) -> int:
    from benchmark.data.build import DEFAULT_PRESET, PRESETS, BuildConfig, WriterSettings, build_dataset
    from benchmark.data.reference import reference_note

    if args.scenes is not None and args.scenes < 1:
        raise UserError(f"--scenes: must be a positive integer, got {args.scenes}")
    if args.seed < 0:
        raise UserError(f"--seed: must be a non-negative integer, got {args.seed}")
    if args.preset is not None and args.scenes is not None:
        raise UserError("--preset and --scenes exclude each other (a preset is a scene count)")
    if args.workers < 1:
        raise UserError(f"--workers: must be a positive integer (1: build in this process), got {args.workers}")
    if args.engine == "ray":
        from benchmark.engines.ray_engine import require_ray

        require_ray()  # a UserError saying how to install it
    args.out = args.out or f"data/forscene-{args.source}"
    check_output_folder(args.out, "--out")  # a file, or a folder we cannot write: refused before any work
    if not 0 <= args.png_compression <= 9:
        raise UserError(f"--png-compression: must be 0-9, got {args.png_compression}")
    config = BuildConfig(seed=args.seed, writer=WriterSettings(parquet_compression=args.parquet_compression,
                                                               png_compression=args.png_compression),
                         arithmetic=args.arithmetic)

    if args.source == "procedural":
        from benchmark.sources import ProceduralSource

        scenes = args.scenes if args.scenes is not None else PRESETS[args.preset or DEFAULT_PRESET]
        if scenes < 3:
            raise UserError(f"--scenes {scenes}: a dataset needs 3 scenes or more (the first three of every block of "
                            "10 are one train, one val and one test scene, and every split must have one)")
        source = ProceduralSource(scenes=scenes)
    elif args.source == "sunrgbd":
        if args.root is None:
            raise UserError("--source sunrgbd needs --root PATH (the SUN RGB-D folder)")
        from benchmark.scenes.sunrgbd import SunRgbdSource

        source = SunRgbdSource(args.root, split_file=args.split_file, limit=args.scenes,
                               wall_thickness=config.physics.wall_thickness)
    else:  # argparse restricts the choices
        raise UserError(f"unknown --source {args.source!r}")
    shards = None
    if args.engine == "ray":  # each scene a Ray task (benchmark.engines.ray_engine); the build stays engine-free
        import functools

        from benchmark.engines.ray_engine import build_shards

        shards = functools.partial(build_shards, address=args.ray_address)
    manifest = build_dataset(source, args.out, config, workers=args.workers, progress=not args.quiet, shards=shards)
    c = manifest["counts"]
    print(f"dataset {args.out}: {c['scenes']} scenes, {c['pushes']} pushes "
          f"(by split {c['pushes_by_split']}), dataset ID {manifest['dataset_id'][:12]} (file checksum "
          f"{manifest['checksum'][:12]})")
    note = reference_note(manifest)
    if note:
        print(note, file=sys.stderr)
    if "build_report" in manifest:
        print(json.dumps(manifest["build_report"], indent=1))
    return 0


def cmd_data_info(args) -> int:
    from benchmark.data.info import dataset_info, format_info

    if args.no_verify and args.full_verify:
        raise UserError("--no-verify and --full-verify exclude each other")
    print(format_info(dataset_info(args.dir, verify=not args.no_verify, full=args.full_verify)))
    return 0


def cmd_data_show(args) -> int:
    from benchmark.eval.show import show_sample

    check_png_out(args.out, "--out")
    path = show_sample(args.dir, args.sample, args.out)
    print(f"wrote {path}")
    return 0


ARITHMETIC_MODES = ("numpy", "fixed")  # benchmark.arith.MODES, the default first (not imported: it loads numpy)
HAND_OPTIONS = ("scene", "object", "point", "force", "level")  # simulate: a push given by hand
STORED_OPTIONS = ("data", "push")  # simulate: a push of a dataset


def _simulate_form(args) -> str:
    """``"push"`` (a stored push: --data and --push) or ``"hand"`` (--scene, --object, --point, --force); a
    one-line UserError when an option is missing or the two forms are mixed."""
    hand = [f"--{k}" for k in HAND_OPTIONS if getattr(args, k) is not None]
    stored = [f"--{k}" for k in STORED_OPTIONS if getattr(args, k) is not None]
    if stored and hand:
        raise UserError(f"simulate: the stored-push form ({' '.join(stored)}) takes the scene, object, point and "
                        f"force from the dataset: drop {', '.join(hand)}")
    if stored:
        if args.push is None:
            raise UserError(f"simulate --data {args.data}: name the push to re-run with --push ID (a push_id of the "
                            "dataset's push table)")
        if args.data is None:
            raise UserError(f"simulate --push {args.push}: name its dataset folder with --data DIR")
        return "push"
    missing = [f"--{k}" for k in HAND_OPTIONS[:4] if getattr(args, k) is None]
    if missing:
        raise UserError(f"simulate: missing {', '.join(missing)}: give --scene, --object, --point and --force (a push "
                        "by hand) or --data DIR --push ID (a push of a dataset)")
    return "hand"


def _stored_push(data, push_id: str):
    """(manifest, its row of the push table, scene) of push ``push_id`` of the dataset folder ``data``;
    UserError naming the id and the dataset when it has no such push."""
    from pathlib import Path

    from benchmark.data.format import load_manifest, load_pushes
    from benchmark.scenes.model import load_scene

    manifest = load_manifest(data)
    table = load_pushes(data)
    rows = table[table["push_id"] == push_id]
    if rows.empty:
        example = f", e.g. {table['push_id'].iloc[0]!r}" if len(table) else ""
        raise UserError(f"--push {push_id!r}: no such push in dataset {data} ({len(table)} pushes{example})")
    row = rows.iloc[0]
    return manifest, row, load_scene(Path(data) / "scenes" / row["scene_id"] / "scene.json")


def simulate_push(scene, object_id: int, point, impulse, config, samples: int = 0) -> dict:
    """Push one object of ``scene`` with ``config``'s physics and quantiser: the trajectory's samples, the
    label, the events, the free-space label and, with ``samples``, the outcome distribution under
    ``config.outcomes.noise`` (draws seeded by ``config.seed``), as a JSON-ready dict."""
    from benchmark import arith

    with arith.arithmetic(config.arithmetic):  # the dataset's arithmetic, as its build simulated
        return _simulate_push(scene, object_id, point, impulse, config, samples)


def _simulate_push(scene, object_id: int, point, impulse, config, samples: int) -> dict:
    import numpy as np

    from benchmark.data.build import outcome_distribution
    from benchmark.data.build import trajectory_label as label_of
    from benchmark.labels.directions import describe
    from benchmark.sim.physics import Simulator, free_space_scene

    obj = scene.object(object_id)
    impulse = np.asarray(impulse, float)
    point = [float(x) for x in point]
    labels_cfg = config.labels
    with Simulator(scene, config.physics) as sim:
        traj = sim.push(obj.id, point, impulse, events=True)
        velocities = traj.sampled_velocities(labels_cfg.sample_ticks)
        labels = label_of(traj, config)
        ev = traj.events
        result = {
            "scene": scene.scene_id, "object": obj.id, "category": obj.category, "static": obj.immovable,
            "unstable_while_settling": obj.id in sim.unstable,
            "impulse": impulse.tolist(), "point": point,
            "ticks": traj.ticks, "rested": traj.rested,
            "sample_ticks": list(labels_cfg.sample_ticks),
            "velocities": velocities.round(6).tolist(),
            "labels": labels.tolist(), "names": describe(labels),
            "final_position": traj.position[-1].round(6).tolist() if traj.ticks else None,
            "events": {"moved": ev.moved, "displacement_m": round(ev.displacement_m, 6),
                       "touched_wall": ev.touched_wall, "touched_objects": list(ev.touched_objects),
                       "fell": ev.fell, "toppled": ev.toppled, "max_tilt_deg": round(ev.max_tilt_deg, 3)},
        }
    if not obj.immovable:
        free, offset = free_space_scene(scene, obj.id)
        with Simulator(free, config.physics) as alone:
            free_labels = label_of(alone.push(obj.id, np.asarray(point) + offset, impulse), config)
        result["free_space_labels"] = free_labels.tolist()
        result["scene_decided"] = bool((free_labels != labels).any())
    if samples:
        from dataclasses import replace

        config = replace(config, outcomes=replace(config.outcomes, samples=samples))
        rng = np.random.default_rng(np.random.SeedSequence([config.seed, 1]))
        dist = outcome_distribution(scene, [(obj.id, np.asarray(point, float), impulse)], rng, config)[0]
        result["outcomes"] = {"samples": samples, "noise": config.outcomes.noise.to_dict(), "seed": config.seed,
                              "sequences": [{"labels": list(k), "names": describe(np.array(k)), "share": n / samples}
                                            for k, n in sorted(dist.items(), key=lambda kv: (-kv[1], kv[0]))]}
    return result


def _beside_stored(result: dict, row, data, manifest) -> dict:
    """``result`` of a re-simulated stored push with the stored label beside the new one and whether they agree."""
    from benchmark.data.format import LABEL_COLUMNS
    from benchmark.labels.directions import describe

    stored = [int(row[c]) for c in LABEL_COLUMNS]
    out = {"dataset": str(data), "dataset_id": manifest.get("dataset_id"), "push_id": row["push_id"]}
    for key, value in result.items():
        out[key] = value
        if key == "names":
            out.update(stored_labels=stored, stored_names=describe(stored), agrees=result["labels"] == stored,
                       stored_ticks=int(row["ticks"]))
    return out


def cmd_simulate(args) -> int:
    import sys
    from dataclasses import replace

    from benchmark.data.build import BuildConfig, build_config_of

    if args.samples < 0:
        raise UserError(f"--samples: must be a non-negative integer, got {args.samples}")
    if args.seed < 0:
        raise UserError(f"--seed: must be a non-negative integer, got {args.seed}")
    if _simulate_form(args) == "push":
        from benchmark.data.format import check_simulator

        manifest, row, scene = _stored_push(args.data, args.push)
        warning = check_simulator(manifest, args.data)  # another pybullet may not reproduce the stored label
        if warning:
            print(f"WARNING: {warning}", file=sys.stderr, flush=True)
        config = replace(build_config_of(manifest, f"{args.data}/manifest.json"), seed=args.seed)
        result = simulate_push(scene, int(row["object_id"]), row[["impact_x", "impact_y", "impact_z"]].tolist(),
                               row[["force_x", "force_y", "force_z"]].to_numpy(float), config, args.samples)
        result, where = _beside_stored(result, row, args.data, manifest), f"{args.data}: push {args.push}"
    else:
        from benchmark.scenes.model import load_scene

        scene = load_scene(args.scene)
        scene.object(args.object)  # a SceneError naming the known ids before the options are read
        point = parse_vector(args.point, 3, "--point")
        force = parse_vector(args.force, 3, "--force")
        level = 1 if args.level is None else args.level
        if level < 1:
            raise UserError(f"--level: must be a positive integer, got {level}")
        impulse = [f * level for f in force]
        result = simulate_push(scene, args.object, point, impulse, BuildConfig(seed=args.seed), args.samples)
        where = f"{args.scene}: object {args.object}"
    try:
        text = json.dumps(result, indent=1, allow_nan=False)  # valid JSON or an error, never NaN
    except ValueError:
        from benchmark.errors import PhysicsError

        raise PhysicsError(f"{where}: the result holds a non-finite number") from None
    print(text)
    return 0


def add_parsers(sub) -> None:
    data = sub.add_parser("data", help="build and inspect datasets")
    dsub = data.add_subparsers(dest="data_command", required=True)
    b = dsub.add_parser("build", help="build (or resume) a dataset")
    b.add_argument("--source", choices=["procedural", "sunrgbd"], default="procedural",
                   help="procedural rooms (built in, the default) or SUN RGB-D layouts (needs --root)")
    b.add_argument("--preset", choices=("standard", "small", "tiny"), default=None,
                   help="procedural: standard (960 scenes, the reference dataset, the default), small (100), tiny (10: "
                        "every split, seconds)")
    b.add_argument("--scenes", type=int, default=None,
                   help="procedural: number of scenes instead of a preset; sunrgbd: at most this many (default all)")
    b.add_argument("--seed", type=int, default=0, help="seed of the scenes, pushes and noise draws (default 0)")
    b.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    b.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: --workers processes here (default); ray: each scene a Ray task (pip install -e '.[ray]')")
    b.add_argument("--ray-address", default=None, metavar="ADDR|auto",
                   help="with --engine ray: the cluster to join (default: start a local Ray instance)")
    b.add_argument("--out", default=None, help="dataset folder (default data/forscene-<source>)")
    b.add_argument("--root", default=None, help="sunrgbd: the SUN RGB-D root folder")
    b.add_argument("--split-file", default=None, help="sunrgbd: allsplit.mat (default: look under the root)")
    b.add_argument("--parquet-compression", choices=("snappy", "zstd", "gzip", "none"), default="snappy",
                   help="how the tables are encoded (changes the checksum, never the dataset ID; default snappy)")
    b.add_argument("--png-compression", type=int, default=3, metavar="0-9",
                   help="zlib level of the PNGs (changes the checksum, never the dataset ID; default 3)")
    b.add_argument("--arithmetic", choices=ARITHMETIC_MODES, default=ARITHMETIC_MODES[0],
                   help="numpy: numpy's products, as the reference build was made (its content depends on the CPU's "
                        "BLAS kernel; the default); fixed: a fixed order of IEEE operations, the same content on every "
                        "CPU, another dataset ID (docs/dataset.md, 'The CPU')")
    add_quiet(b)
    b.set_defaults(func=cmd_data_build)
    i = dsub.add_parser("info", help="counts and histograms of a dataset")
    i.add_argument("dir", help="the dataset folder (e.g. data/forscene-procedural)")
    i.add_argument("--no-verify", action="store_true",
                   help="skip recomputing the dataset checksum from the files (faster; edits go unnoticed)")
    i.add_argument("--full-verify", action="store_true",
                   help="hash every file again (by default files whose size and time are unchanged since the "
                        "last check are trusted)")
    i.set_defaults(func=cmd_data_info)
    s = dsub.add_parser("show", help="draw one push: image, box, force arrow, true motion, force image")
    s.add_argument("dir", help="the dataset folder (e.g. data/forscene-procedural)")
    s.add_argument("--sample", required=True, help="a push_id or a row number")
    s.add_argument("--out", required=True, help="output PNG")
    s.set_defaults(func=cmd_data_show)

    cli_sunrgbd.add_parsers(dsub)

    sim = sub.add_parser("simulate", help="push an object of a scene JSON, or re-run a dataset's push; print the motion",
                         description="Push one object of a scene JSON with the default physics (--scene, --object, "
                                     "--point, --force), or re-run a stored push of a dataset with the physics its "
                                     "manifest records (--data, --push: the stored label is printed beside the new "
                                     "one, with whether they agree), and print, as JSON, the trajectory's samples, the "
                                     "label, the events, the free-space label and, with --samples K, the outcome "
                                     "distribution under the perception-limit noise.")
    sim.add_argument("--scene", default=None, help="a scene JSON (a dataset's scenes/<id>/scene.json)")
    sim.add_argument("--object", default=None, type=int, help="the id of the object to push")
    sim.add_argument("--point", default=None, help="X,Y,Z impact point, world metres")
    sim.add_argument("--force", default=None, help="FX,FY,FZ impulse, N s (multiplied by --level)")
    sim.add_argument("--level", type=int, default=None,
                     help="magnitude level: the impulse is multiplied by it (default 1)")
    sim.add_argument("--data", default=None, metavar="DIR", help="a dataset folder whose push --push re-runs")
    sim.add_argument("--push", default=None, metavar="ID",
                     help="the push_id of the push to re-run (<scene_id>/<object_id>/<point_index>/<level>)")
    sim.add_argument("--samples", type=int, default=0, metavar="K",
                     help="also re-simulate K times under the perception-limit noise and print the outcome "
                          "distribution (default 0: none)")
    sim.add_argument("--seed", type=int, default=0, help="seed of the noise draws of --samples (default 0)")
    sim.set_defaults(func=cmd_simulate)
