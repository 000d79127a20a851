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
        trajectories.npz       every push's whole trajectory (per tick position, orientation, velocities)
        metadata.json          written last: seed, build-parameter digest, file checksums, counts

The manifest's ``checksum`` is :func:`dataset_checksum` of the shards' recorded file hashes and the table's
hash; ``benchmark.data.verify`` recomputes it from the files. ``benchmark.data.build`` writes this format.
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
from benchmark.labels.directions import SEQUENCE_LENGTH

# 2: procedural split 60 : 15 : 25, walls close only convex corners (physics = rendering), full-precision
#    scene JSON, the force image's saturation from the impulse |J| (recorded under conventions)
FORMAT_VERSION = "forscene-dataset/2"
SPLITS = ("train", "val", "test")  # the split names of the push table
LABEL_COLUMNS = [f"label_{t}" for t in range(SEQUENCE_LENGTH)]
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
]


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


def table_content_digest(table) -> str:
    """sha256 of what the push table *says*, independent of how it was written: the ``PUSH_COLUMNS`` in order,
    each as little-endian int64 (integers, booleans), float64 (floats, the 18 velocities per row) or UTF-8
    strings separated by 0x1f (missing: 0x00). The manifest's ``checksum`` hashes the files' bytes, which carry
    the writer's version (parquet's ``created_by``, pandas' metadata, PNG and zip encoders), so the same labels
    built with another pyarrow, pandas or OpenCV get another checksum but the same content digest."""
    import numpy as np
    import pandas as pd

    h = hashlib.sha256()
    for name in PUSH_COLUMNS:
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


def dataset_checksum(shard_files: list[tuple[str, dict[str, str]]], table_sha256: str) -> str:
    """The manifest's checksum: ``(scene_id, {file name: sha256})`` per shard in scene order, then the table."""
    h = hashlib.sha256()
    for scene_id, files in shard_files:
        for name, digest in sorted(files.items()):
            h.update(f"scenes/{scene_id}/{name}:{digest}\n".encode())
    h.update(f"pushes.parquet:{table_sha256}\n".encode())
    return h.hexdigest()


def typed_table(table):
    """Fixed column dtypes, so an empty shard and a full one concatenate to the same schema."""
    ints = ["impact_u", "impact_v", "object_id", "image_width", "image_height", "level", "n_levels", "point_index", "seq_len", "ticks"]
    floats = ["box_x0", "box_y0", "box_x1", "box_y1", "impact_x", "impact_y", "impact_z",
              "force_x", "force_y", "force_z", "azimuth_deg"]
    table = table.astype({**{c: "int32" for c in ints}, **{c: "int8" for c in LABEL_COLUMNS},
                          **{c: "float64" for c in floats}, "rested": "bool"})
    for c in ("push_id", "scene_id", "category", "split", "rgb_path", "depth_path"):
        table[c] = table[c].astype(object)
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


def load_pushes(path: str | os.PathLike):
    """The push table of a dataset folder as a pandas DataFrame (manifest checked first)."""
    import pandas as pd

    load_manifest(path)
    table_path = Path(path) / "pushes.parquet"
    try:
        table = pd.read_parquet(table_path)
    except Exception as e:  # pyarrow raises several types for a corrupt file
        raise DatasetError(f"{table_path}: unreadable push table ({e})") from None
    missing = [c for c in PUSH_COLUMNS if c not in table.columns]
    if missing:
        raise DatasetError(f"{table_path}: the push table lacks column(s) {', '.join(missing)}")
    return table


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


def labels_of(table) -> np.ndarray:
    """The (N, 6) int64 label array of a push table."""
    return table[LABEL_COLUMNS].to_numpy(np.int64)


def impulse_magnitude(table) -> np.ndarray:
    """|J| of each push of a push table, N s (the impulse is horizontal: ``force_x``, ``force_y``)."""
    return np.hypot(table["force_x"].to_numpy(np.float64), table["force_y"].to_numpy(np.float64))
