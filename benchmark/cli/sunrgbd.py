"""``forscene-bench data export-sunrgbd``: procedural scenes written in the SUN RGB-D folder layout.

A user can then run a SUN RGB-D tool chain (ours: ``data build --source sunrgbd --root ROOT``) without the
download. Wired into the command line by ``benchmark.cli`` through :func:`add_parsers`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchmark.errors import SunRgbdError, UserError
from benchmark.files.atomic import check_output_folder

HELP = "write procedural scenes in the SUN RGB-D folder layout (image/, depth/, annotation3Dfinal/, ...)"
DESCRIPTION = """\
Write scenes in the SUN RGB-D folder layout under ROOT/<source>/<scene_id>/: image/<id>.jpg, depth/<id>.png
(16-bit millimetres rotated left by 3 bits, as SUN RGB-D stores them), intrinsics.txt, extrinsics/*.txt,
annotation3Dfinal/index.json (the boxes), annotation3Dlayout/index.json (the room), annotation2Dfinal/index.json
(each box's projected outline) and scene.txt. Each scene folder is written atomically. The world is moved so
the camera is at the origin, as in SUN RGB-D. Read the result back with
`forscene-bench data build --source sunrgbd --root ROOT`.

SCENES is either
  * a number N: generate and render N procedural scenes (ids proc-000000, ...), the same scenes and images
    as `forscene-bench data build --scenes N --seed SEED` would make; or
  * a dataset folder made by `forscene-bench data build`: its scenes are exported with the images it holds
    (nothing is re-rendered)."""


def add_parsers(data_subparsers) -> None:
    """Add ``export-sunrgbd`` to the sub-commands of ``forscene-bench data``."""
    p = data_subparsers.add_parser("export-sunrgbd", help=HELP, description=DESCRIPTION,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenes", metavar="SCENES",
                   help="a number of procedural scenes to generate, or a dataset folder built by `data build`")
    p.add_argument("--out", required=True, metavar="ROOT", help="the SUN RGB-D-style root folder to write into")
    p.add_argument("--seed", type=int, default=0, help="with a number of scenes: the dataset seed (default 0)")
    p.add_argument("--overwrite", action="store_true", help="replace scene folders that already exist")
    p.set_defaults(func=cmd_export_sunrgbd)


def _scenes_from_dataset(folder: Path):
    """[(scene, loader)] of every complete shard of a dataset folder, in scene order; ``loader()`` gives
    (rgb, depth metres). Scene JSONs are read now (cheap), images only when loaded."""
    import numpy as np

    from benchmark.data.format import load_manifest, read_shard_metadata
    from benchmark.files.images import read_depth, read_rgb
    from benchmark.scenes.model import load_scene

    load_manifest(folder)  # a clear DatasetError for a folder that is not a complete dataset
    shards = sorted(p for p in (folder / "scenes").iterdir() if p.is_dir() and not p.name.startswith("."))
    out = []
    for shard in shards:
        if read_shard_metadata(shard) is None:
            continue  # incomplete shard
        scene = load_scene(shard / "scene.json")

        def load(shard=shard, scene=scene):
            rgb = read_rgb(shard / (scene.rgb or "rgb.png"), error=SunRgbdError)
            depth_mm = read_depth(shard / (scene.depth or "depth.png"), error=SunRgbdError)
            return rgb, depth_mm.astype(np.float32) / 1000.0

        out.append((scene, load))
    return out


def _scenes_generated(n: int, seed: int):
    """(scene, rgb, depth) of the first ``n`` procedural scenes, exactly as ``data build`` makes them."""
    from benchmark.data.build import scene_rng
    from benchmark.sources import ProceduralSource

    source = ProceduralSource(scenes=n)
    for sid in source.scene_ids():
        load_rng, _ = scene_rng(seed, sid).spawn(2)  # the builder's split of the scene's stream
        images = source.load(sid, load_rng)
        yield images.scene, images.rgb, images.depth


def _check_targets(folders: list[Path], overwrite: bool) -> None:
    """Before anything is written: no two scenes share a folder, and none exists unless ``overwrite``."""

    seen: set[Path] = set()
    for folder in folders:
        if folder in seen:
            raise SunRgbdError(f"{folder}: two scenes would be written here (same source and scene_id)")
        seen.add(folder)
        if folder.exists() and not overwrite:
            raise SunRgbdError(f"{folder}: already exists (use --overwrite to replace it); nothing was written")


def cmd_export_sunrgbd(args) -> int:
    from benchmark.scenes.sunrgbd.export import export_folder, export_scene

    target = Path(args.scenes)
    out = Path(args.out)
    if target.is_dir():
        listed = _scenes_from_dataset(target)
        if not listed:
            raise UserError(f"{target}: no complete scenes to export")
        folders = [export_folder(scene, out, by_source=True) for scene, _ in listed]
        scenes = ((scene, *load()) for scene, load in listed)
    else:
        try:
            n = int(args.scenes)
        except ValueError:
            raise UserError(f"SCENES: {args.scenes!r} is neither a dataset folder nor a number of scenes") from None
        if n < 1:
            raise UserError(f"SCENES: the number of scenes must be positive, got {n}")
        from benchmark.sources import ProceduralSource

        folders = [out / ProceduralSource.name / sid for sid in ProceduralSource(scenes=n).scene_ids()]
        scenes = _scenes_generated(n, args.seed)
    check_output_folder(out, "--out")
    _check_targets(folders, args.overwrite)
    written = 0
    for scene, rgb, depth in scenes:
        folder = export_scene(scene, rgb, depth, out, folder=f"{scene.source or 'scenes'}/{scene.scene_id}",
                              overwrite=args.overwrite)
        written += 1
        print(f"wrote {folder}")
    print(f"{written} scene(s) in the SUN RGB-D layout under {out}; read them back with "
          f"`forscene-bench data build --source sunrgbd --root {out}`")
    return 0
