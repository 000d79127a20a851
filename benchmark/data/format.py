"""The dataset format on disk: its version, the push table's columns, readers and file hashes.

Layout of a dataset folder::

    manifest.json              format version, source, every generator parameter, seed, package versions,
                               counts, label convention (the 17 direction vectors), content checksum
    pushes.parquet             one row per push (see PUSH_COLUMNS)
    scenes/<scene_id>/
        scene.json             the scene JSON (benchmark.scenes.model)
        rgb.png | rgb.jpg      the image the models see
        depth.png              uint16 millimetres, 0 = invalid
        instances.png          uint16 object id per pixel, 0 = none
        pushes.parquet         this scene's rows of the table
        outcomes.parquet       this scene's rows of the outcome table
        trajectories.npz       every push's whole trajectory (per tick position, orientation, velocities)
        metadata.json          written last: seed, build-parameter digest, pybullet version, file checksums,
                               content digest, counts
    outcomes.parquet           the outcome distributions: one row per (push, distinct sequence) of the val and
                               test pushes (OUTCOME_COLUMNS); a push's counts sum to its n_outcomes

Two identities (format 3):

* ``dataset_id`` names the *content*: :func:`dataset_id` of every shard's :func:`shard_content_digest` (the
  scene JSON as parsed, the decoded pixels of every image the build encoded, the bytes of an image copied from
  the source, the push and outcome tables' values, the trajectories' arrays) and the root tables' values. The
  same generator, parameters and seed give the same ID whatever pyarrow, pandas or OpenCV wrote the files.
  The manifest, the MLflow tags, the leaderboard, ``--resume`` and submissions use it.
* ``checksum`` hashes the files' *bytes*: the integrity check ``benchmark.data.verify`` recomputes.

``benchmark.data.build`` writes this format.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import numpy as np

from benchmark import __version__
from benchmark.errors import DatasetError
from benchmark.files.images import read_pixels
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH

# 2: procedural split 60 : 15 : 25, walls close only convex corners (physics = rendering), full-precision
#    scene JSON, the force image's saturation from the impulse |J| (recorded under conventions)
# 3: the dataset ID from content; procedural split in blocks of 10 (5 : 1 : 4); events, free-space labels and
#    outcome distributions; static bodies as plain rigid bodies in the simulator
FORMAT_VERSION = "forscene-dataset/3"
SPLITS = ("train", "val", "test")  # the split names of the push table
LABEL_COLUMNS = [f"label_{t}" for t in range(SEQUENCE_LENGTH)]
FREE_LABEL_COLUMNS = [f"free_label_{t}" for t in range(SEQUENCE_LENGTH)]  # the push with the object alone
OUTCOME_COLUMNS = ["push_id", *LABEL_COLUMNS, "count"]
PUSH_COLUMNS = [
    "push_id",  # "<scene_id>/<object_id>/<point_index>/<level>", unique, stable across rebuilds
    "scene_id", "object_id", "category", "split",
    "image_width", "image_height",  # source image size in pixels
    "box_x0", "box_y0", "box_x1", "box_y1",  # the object's 2D box, pixels
    "impact_u", "impact_v",  # the impact pixel: integer column and row at source resolution (centre = +0.5)
    "impact_x", "impact_y", "impact_z",  # the impact point on the box, world metres
    "force_x", "force_y", "force_z",  # the impulse, N s (force_z = 0)
    "azimuth_deg", "level", "n_levels", "point_index",
    *LABEL_COLUMNS,  # 6 labels, 0-16 directions, 17 stop, padded with stop
    "seq_len",  # the paper's length: labels up to and including the first stop (no motion = 1)
    "ticks", "rested",  # simulated ticks; whether the object came to rest before the tick cap
    "velocities",  # 18 floats: the 6 sampled centre-of-mass velocities (x, y, z), m/s
    "rgb_path", "depth_path",  # relative to the dataset folder
    # format 3: what happened (benchmark.sim.physics, "Events"), the free-space label, the distribution's size
    "moved", "displacement_m", "touched_wall", "touched_object",
    "touched_objects",  # the other objects' ids touched, comma-separated ("" none)
    "fell", "toppled", "max_tilt_deg",
    *FREE_LABEL_COLUMNS,
    "scene_decided",  # the label differs from the free-space label
    "n_outcomes",  # K re-simulations in outcomes.parquet (val and test), 0 for train
]
EVENT_COLUMNS = ["moved", "touched_wall", "touched_object", "fell", "toppled", "scene_decided"]


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0], "forscene-bench": __version__}
    for name in ("numpy", "pybullet", "opencv-python-headless", "pandas", "pyarrow", "torch", "torchvision"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    return out


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def table_content_digest(table, columns=None) -> str:
    """sha256 of what a table *says*, independent of how it was written: ``columns`` (default ``PUSH_COLUMNS``)
    in order, each as little-endian int64 (integers, booleans), float64 (floats, the 18 velocities per row) or
    UTF-8 strings separated by 0x1f (missing: 0x00). The manifest's ``checksum`` hashes the files' bytes, which
    carry the writer's version (parquet's ``created_by``, pandas' metadata, PNG and zip encoders), so the same
    labels built with another pyarrow, pandas or OpenCV get another checksum but the same content digest."""
    import numpy as np
    import pandas as pd

    h = hashlib.sha256()
    for name in PUSH_COLUMNS if columns is None else columns:
        column = table[name]
        h.update(f"{name}\n".encode())
        if name == "velocities":
            values = np.asarray([np.asarray(v, dtype="<f8").reshape(-1) for v in column], dtype="<f8")
        elif column.dtype.kind in "biu":
            values = column.to_numpy().astype("<i8")
        elif column.dtype.kind == "f":
            values = column.to_numpy().astype("<f8")
        else:
            text = "\x1f".join("\x00" if pd.isna(v) else str(v) for v in column.tolist())
            h.update(text.encode())
            continue
        h.update(np.ascontiguousarray(values).tobytes())
    return h.hexdigest()


def _array_digest(h, name: str, array: np.ndarray) -> None:
    array = np.ascontiguousarray(array)
    h.update(f"{name}:{array.dtype.str}:{list(array.shape)}\n".encode())
    h.update(array.tobytes())


def shard_content_digest(shard: Path, copied: tuple[str, ...] = ()) -> str:
    """sha256 of what a shard folder says, read back from its files: the scene JSON as parsed (keys sorted),
    every PNG's decoded pixels, the bytes of the files in ``copied`` (images copied verbatim from the source,
    whose decoded pixels would depend on the JPEG decoder), the push and outcome tables' values and the
    trajectories' arrays. ``metadata.json`` (which records this digest) is not part of it."""
    import pandas as pd

    shard = Path(shard)
    h = hashlib.sha256()
    for path in sorted(shard.iterdir(), key=lambda p: p.name):
        name = path.name
        if name == "metadata.json" or name.startswith("."):
            continue
        if name in copied:
            h.update(f"{name}:bytes\n".encode())
            h.update(path.read_bytes())
        elif name.endswith(".json"):
            h.update(f"{name}:json\n".encode())
            h.update(json.dumps(json.loads(path.read_text()), sort_keys=True).encode())
        elif name.endswith(".png"):
            _array_digest(h, name, read_pixels(path))
        elif name == "pushes.parquet":
            h.update(f"{name}:{table_content_digest(pd.read_parquet(path))}\n".encode())
        elif name == "outcomes.parquet":
            h.update(f"{name}:{table_content_digest(pd.read_parquet(path), OUTCOME_COLUMNS)}\n".encode())
        elif name.endswith(".npz"):
            with np.load(path) as arrays:
                for key in sorted(arrays.files):
                    _array_digest(h, f"{name}/{key}", arrays[key])
        else:  # any other file: its bytes
            h.update(f"{name}:bytes\n".encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def dataset_id(shard_contents: list[tuple[str, str]], table_content: str, outcomes_content: str) -> str:
    """The dataset ID (format 3): sha256 of the format version, ``(scene_id, shard content digest)`` per shard
    in scene order, and the root push and outcome tables' content digests. Shown by its first 12 characters."""
    h = hashlib.sha256(f"{FORMAT_VERSION}\n".encode())
    for scene_id, digest in shard_contents:
        h.update(f"scenes/{scene_id}:{digest}\n".encode())
    h.update(f"pushes:{table_content}\noutcomes:{outcomes_content}\n".encode())
    return h.hexdigest()


def dataset_checksum(shard_files: list[tuple[str, dict[str, str]]], table_sha256: str,
                     outcomes_sha256: str | None = None) -> str:
    """The manifest's checksum: ``(scene_id, {file name: sha256})`` per shard in scene order, then the table
    (and, format 3, the outcome table)."""
    h = hashlib.sha256()
    for scene_id, files in shard_files:
        for name, digest in sorted(files.items()):
            h.update(f"scenes/{scene_id}/{name}:{digest}\n".encode())
    h.update(f"pushes.parquet:{table_sha256}\n".encode())
    if outcomes_sha256 is not None:
        h.update(f"outcomes.parquet:{outcomes_sha256}\n".encode())
    return h.hexdigest()


def typed_table(table):
    """Fixed column dtypes, so an empty shard and a full one concatenate to the same schema."""
    ints = ["impact_u", "impact_v", "object_id", "image_width", "image_height", "level", "n_levels", "point_index",
            "seq_len", "ticks", "n_outcomes"]
    floats = ["box_x0", "box_y0", "box_x1", "box_y1", "impact_x", "impact_y", "impact_z",
              "force_x", "force_y", "force_z", "azimuth_deg", "displacement_m", "max_tilt_deg"]
    bools = ["rested", "moved", "touched_wall", "touched_object", "fell", "toppled", "scene_decided"]
    table = table.astype({**{c: "int32" for c in ints}, **{c: "int8" for c in LABEL_COLUMNS + FREE_LABEL_COLUMNS},
                          **{c: "float64" for c in floats}, **{c: "bool" for c in bools}})
    for c in ("push_id", "scene_id", "category", "split", "rgb_path", "depth_path", "touched_objects"):
        table[c] = table[c].astype(object)
    return table


def typed_outcomes(table):
    """The outcome table's fixed dtypes (an empty shard's and a full one's concatenate to one schema)."""
    table = table.astype({**{c: "int8" for c in LABEL_COLUMNS}, "count": "int32"})
    table["push_id"] = table["push_id"].astype(object)
    return table


def read_shard_metadata(shard: Path) -> dict | None:
    """A shard's metadata, or None when the shard is incomplete or unreadable."""
    try:
        return json.loads((shard / "metadata.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


# ---- reading -------------------------------------------------------------------------------------------------
def load_manifest(path: str | os.PathLike) -> dict:
    """The manifest of a dataset folder, checked for the format version; DatasetError names the problem."""
    path = Path(path)
    manifest = path / "manifest.json"
    if not path.is_dir():
        raise DatasetError(f"{path}: no such dataset folder (build one with `forscene-bench data build --out {path}`)")
    if not manifest.exists():
        raise DatasetError(f"{manifest}: missing; {path} is not a complete dataset (an interrupted build? run it again)")
    try:
        m = json.loads(manifest.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{manifest}: unreadable ({e})") from None
    if m.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{manifest}: field 'format_version' is {m.get('format_version')!r}; this version reads "
                           f"{FORMAT_VERSION!r}: rebuild it (delete {path} and run `forscene-bench data build --out "
                           f"{path}` with the same --source / --scenes / --seed)")
    return m


def _read_table(table_path: Path, columns: list[str], what: str):
    """A parquet table with (at least) ``columns``; DatasetError naming the file when it is missing, unreadable
    or lacks a column (``what``: "push table", "outcome table")."""
    import pandas as pd

    try:
        table = pd.read_parquet(table_path)
    except FileNotFoundError:
        raise DatasetError(f"{table_path}: missing; rebuild the dataset") from None
    except Exception as e:  # pyarrow raises several types for a corrupt file
        raise DatasetError(f"{table_path}: unreadable {what} ({e})") from None
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise DatasetError(f"{table_path}: the {what} lacks column(s) {', '.join(missing)}")
    return table


def load_pushes(path: str | os.PathLike):
    """The push table of a dataset folder as a pandas DataFrame (manifest checked first)."""
    load_manifest(path)
    return _read_table(Path(path) / "pushes.parquet", PUSH_COLUMNS, "push table")


def check_push_columns(path: str | os.PathLike) -> None:
    """DatasetError naming the missing columns of a dataset's push table; reads only the Parquet schema (fast),
    so a run can refuse a damaged table before it creates anything."""
    import pyarrow.parquet as pq

    table_path = Path(path) / "pushes.parquet"
    try:
        names = set(pq.read_schema(table_path).names)
    except Exception as e:  # pyarrow raises several types for a corrupt file
        raise DatasetError(f"{table_path}: unreadable push table ({e})") from None
    missing = [c for c in PUSH_COLUMNS if c not in names]
    if missing:
        raise DatasetError(f"{table_path}: the push table lacks column(s) {', '.join(missing)}")


def check_labels(table, path: str | os.PathLike) -> None:
    """DatasetError naming the column, a push and the value when a label of the push table is not a class index
    (0-16 a direction, 17 stop): what ``--no-verify`` lets through from an edited table."""
    for column in [c for c in (*LABEL_COLUMNS, *FREE_LABEL_COLUMNS) if c in table.columns]:
        values = table[column].to_numpy()
        bad = ~np.isin(values, np.arange(NUM_CLASSES))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise DatasetError(f"{Path(path) / 'pushes.parquet'}: {column} of push {table['push_id'].iloc[i]!r} is "
                               f"{values[i]!r}, not a class 0-{NUM_CLASSES - 1} ({int(bad.sum())} such labels)")


def load_outcome_table(path: str | os.PathLike):
    """The outcome table of a dataset folder (``OUTCOME_COLUMNS``), a pandas DataFrame; DatasetError if it is
    missing (a format-3 dataset has one), unreadable or lacks a column."""
    return _read_table(Path(path) / "outcomes.parquet", OUTCOME_COLUMNS, "outcome table")


def dataset_key(manifest: dict) -> str:
    """The name results are keyed by: the content ``dataset_id`` (format 3), else the file checksum (older
    formats, whose results are superseded)."""
    return manifest.get("dataset_id") or manifest["checksum"]


def pybullet_version() -> str | None:
    return package_versions().get("pybullet")


def check_simulator(manifest: dict, where, strict: bool = False) -> str | None:
    """The labels were simulated with the manifest's pybullet; another version may simulate the same push
    differently (Bullet's solver changes between releases). Returns a one-line warning, or raises DatasetError
    with it when ``strict`` (re-simulating into the dataset: a resumed build). None when the versions agree."""
    built = (manifest.get("package_versions") or {}).get("pybullet") if "package_versions" in manifest \
        else manifest.get("pybullet")
    here = pybullet_version()
    if built is None or built == here:
        return None
    message = (f"{where}: simulated with pybullet {built}, this environment has pybullet {here}: re-simulated "
               f"pushes (the physics oracle, `simulate`) may not reproduce the stored labels; install "
               f"pybullet=={built} (the lock file constraints.txt does)")
    if strict:
        raise DatasetError(message)
    return message


def labels_of(table) -> np.ndarray:
    """The (N, 6) int64 label array of a push table."""
    return table[LABEL_COLUMNS].to_numpy(np.int64)


def impulse_magnitude(table) -> np.ndarray:
    """|J| of each push of a push table, N s (the impulse is horizontal: ``force_x``, ``force_y``)."""
    return np.hypot(table["force_x"].to_numpy(np.float64), table["force_y"].to_numpy(np.float64))
