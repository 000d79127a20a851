"""The input cache: every scene image of a dataset decoded once per input resolution into memory-mapped arrays.

``InputCache(dataset_dir, size).ensure()`` builds ``<dataset>/cache/<H>x<W>/`` if it is missing or stale:
``rgb.npy`` (N_images, H, W, 3) uint8 resized with ``cv2.INTER_AREA``, ``depth.npy`` (N_images, H, W) uint16
millimetres resized with ``cv2.INTER_NEAREST`` (so invalid pixels stay 0), and ``index.json`` recording the
dataset checksum and the image order. The folder is written in a temporary folder and renamed into place
(``benchmark.files.atomic.atomic_folder``); a cache whose checksum differs from the manifest's is rebuilt.
:func:`resize_rgb` / :func:`resize_depth` are the one resizing rule, used here and for a ``predict`` query.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from benchmark.data.format import load_manifest, load_pushes
from benchmark.errors import DatasetError
from benchmark.files.atomic import atomic_folder, write_json
from benchmark.files.images import read_depth, read_rgb
from benchmark.inputs.config import as_size

CACHE_FORMAT = "forscene-input-cache/1"


def resize_rgb(rgb: np.ndarray, size) -> np.ndarray:
    """(h, w, 3) uint8 RGB at source resolution -> (H, W, 3) uint8 at the model input size (cv2.INTER_AREA)."""
    import cv2

    h, w = as_size(size)
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)


def resize_depth(depth: np.ndarray, size) -> np.ndarray:
    """(h, w) uint16 mm -> (H, W) uint16 mm (cv2.INTER_NEAREST: no blend of valid and invalid (0) depth)."""
    import cv2

    h, w = as_size(size)
    return cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST)


class InputCache:
    """Decoded, resized images of one dataset at one resolution, as memory-mapped arrays.

    ``InputCache(dataset_dir, size).ensure()`` builds the cache if it is missing or stale and returns self;
    then ``rgb`` is (N_images, H, W, 3) uint8, ``depth`` (N_images, H, W) uint16 mm and ``image_index`` maps
    a push table's ``rgb_path`` to its row. ``root`` defaults to ``<dataset>/cache``.
    """

    def __init__(self, dataset_dir, size, root=None, workers: int | None = None):
        self.dataset_dir = Path(dataset_dir)
        self.size = as_size(size)
        self.root = Path(root) if root is not None else self.dataset_dir / "cache"
        self.path = self.root / f"{self.size[0]}x{self.size[1]}"
        self.workers = workers or min(4, os.cpu_count() or 1)  # cv2 decodes outside the GIL
        self.rgb: np.ndarray | None = None
        self.depth: np.ndarray | None = None
        self.image_index: dict[str, int] = {}

    def _read_index(self, path: Path) -> dict | None:
        try:
            return json.loads((path / "index.json").read_text())
        except (OSError, json.JSONDecodeError):
            return None

    def is_current(self, checksum: str) -> bool:
        index = self._read_index(self.path)
        return bool(index) and index.get("format") == CACHE_FORMAT and index.get("dataset_checksum") == checksum

    def ensure(self, table=None, checksum: str | None = None) -> InputCache:
        """Build (if missing or stale) and open the cache. ``table`` / ``checksum``: the dataset's, if loaded."""
        if checksum is None:
            checksum = load_manifest(self.dataset_dir)["checksum"]
        if not self.is_current(checksum):
            if table is None:
                table = load_pushes(self.dataset_dir)
            self._build(table, checksum)
        return self.open()

    def open(self) -> InputCache:
        index = self._read_index(self.path)
        if index is None:
            raise DatasetError(f"{self.path}: no input cache here (call ensure() first)")
        self.rgb = np.load(self.path / "rgb.npy", mmap_mode="r")  # (N, H, W, 3) uint8
        self.depth = np.load(self.path / "depth.npy", mmap_mode="r")  # (N, H, W) uint16 mm
        self.image_index = {p: i for i, p in enumerate(index["images"])}
        return self

    def _build(self, table, checksum: str) -> None:
        images = table.drop_duplicates("rgb_path")[["rgb_path", "depth_path", "image_height", "image_width"]]
        images = images.sort_values("rgb_path").reset_index(drop=True)
        h, w = self.size
        n = len(images)
        readers = {"rgb_path": (read_rgb, resize_rgb), "depth_path": (read_depth, resize_depth)}
        with atomic_folder(self.path, overwrite=True) as tmp:  # a stale cache is replaced once the new one is whole
            arrays = {  # written in place by the decoding threads
                "rgb_path": np.lib.format.open_memmap(tmp / "rgb.npy", mode="w+", dtype=np.uint8, shape=(n, h, w, 3)),
                "depth_path": np.lib.format.open_memmap(tmp / "depth.npy", mode="w+", dtype=np.uint16, shape=(n, h, w)),
            }

            def one(i: int) -> None:
                row = images.iloc[i]
                src = (int(row.image_height), int(row.image_width))
                for name, (reader, resize) in readers.items():
                    path = self.dataset_dir / row[name]
                    image = reader(path)
                    if image.shape[:2] != src:
                        raise DatasetError(
                            f"{path}: image is {image.shape[1]}x{image.shape[0]} but the push table says "
                            f"{src[1]}x{src[0]} (fields image_width, image_height)")
                    arrays[name][i] = resize(image, (h, w))

            with ThreadPoolExecutor(self.workers) as pool:
                list(pool.map(one, range(n)))
            for array in arrays.values():
                array.flush()
            arrays.clear()  # close the memmaps before the folder is renamed
            write_json(tmp / "index.json", {
                "format": CACHE_FORMAT, "dataset_checksum": checksum, "size": [h, w], "rgb_resize": "cv2.INTER_AREA",
                "depth_resize": "cv2.INTER_NEAREST", "depth_unit": "mm", "images": images["rgb_path"].tolist(),
                "depth_images": images["depth_path"].tolist()})
