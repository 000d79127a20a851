"""The input cache: every scene image of a dataset decoded once per input resolution into memory-mapped arrays.

``InputCache(dataset_dir, size).ensure()`` builds ``<dataset>/cache/<H>x<W>/`` (a read-only dataset's: in the user
cache, :func:`default_root`) if it is missing or stale:
``rgb.npy`` (N_images, H, W, 3) uint8 resized with ``cv2.INTER_AREA``, ``depth.npy`` (N_images, H, W) uint16
millimetres resized with ``cv2.INTER_NEAREST`` (so invalid pixels stay 0), and ``index.json`` recording the
dataset checksum and the image order. The folder is written in a temporary folder and renamed into place
(``benchmark.files.atomic.atomic_folder``). A cache is rebuilt when it is stale (another dataset checksum, or a
source image whose size or modification time differs from the one recorded at build: an image edited or
truncated after the build is decoded again, and a corrupt one is then a DatasetError naming it) or corrupt (an
unreadable index, an ``.npy`` that is truncated, garbage or of the wrong shape); temporary folders of builds
that were killed are removed first. ``.npy`` files are loaded without pickles.
:func:`resize_rgb` / :func:`resize_depth` are the one resizing rule, used here and for a ``predict`` query.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from benchmark.data.format import load_manifest, load_pushes
from benchmark.errors import DatasetError, UserError
from benchmark.files.atomic import atomic_folder, check_output_folder, clean_stale_temporaries, write_json
from benchmark.files.images import read_depth, read_rgb
from benchmark.files.user_cache import user_cache_dir
from benchmark.inputs.config import as_size

CACHE_FORMAT = "forscene-input-cache/2"  # 2: records each source image's size and modification time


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


def default_root(dataset_dir: Path) -> Path:
    """``<dataset>/cache`` where the dataset folder can be written in; for a read-only dataset (a shared mount,
    a downloaded copy) the user cache's ``inputs/<dataset checksum>`` (:mod:`benchmark.files.user_cache`), so a
    read-only dataset can be trained on and is never written."""
    inside = Path(dataset_dir) / "cache"
    if _writable(inside if inside.is_dir() else Path(dataset_dir)):
        return inside
    return user_cache_dir("inputs") / load_manifest(dataset_dir)["checksum"][:16]


def _writable(folder: Path) -> bool:
    """Whether a file can be created in ``folder`` (``files.atomic.check_output_folder``'s probe: permission
    bits, read-only mounts and ACLs count)."""
    try:
        check_output_folder(folder, "input cache")
    except UserError:
        return False
    return True


class InputCache:
    """Decoded, resized images of one dataset at one resolution, as memory-mapped arrays.

    ``InputCache(dataset_dir, size).ensure()`` builds the cache if it is missing or stale and returns self;
    then ``rgb`` is (N_images, H, W, 3) uint8, ``depth`` (N_images, H, W) uint16 mm and ``image_index`` maps
    a push table's ``rgb_path`` to its row. ``root`` defaults to :func:`default_root`.
    """

    def __init__(self, dataset_dir, size, root=None, workers: int | None = None):
        self.dataset_dir = Path(dataset_dir)
        self.size = as_size(size)
        self.root = Path(root) if root is not None else default_root(self.dataset_dir)
        self.path = self.root / f"{self.size[0]}x{self.size[1]}"
        self.workers = workers or min(4, os.cpu_count() or 1)  # cv2 decodes outside the GIL
        self.rgb: np.ndarray | None = None
        self.depth: np.ndarray | None = None
        self.image_index: dict[str, int] = {}

    def _read_index(self, path: Path) -> dict | None:
        try:
            index = json.loads((path / "index.json").read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return None
        return index if isinstance(index, dict) else None

    def _stamp(self, relative: str) -> list[int] | None:
        """[size in bytes, modification time in ns] of a source image, None if it is missing."""
        try:
            st = (self.dataset_dir / relative).stat()
        except OSError:
            return None
        return [st.st_size, st.st_mtime_ns]

    def is_current(self, checksum: str) -> bool:
        """Same format and dataset checksum, and every source image as it was when the cache was built."""
        index = self._read_index(self.path)
        if not index or index.get("format") != CACHE_FORMAT or index.get("dataset_checksum") != checksum:
            return False
        stamps = index.get("stamps")
        return isinstance(stamps, dict) and all(self._stamp(rel) == stamp for rel, stamp in stamps.items())

    def ensure(self, table=None, checksum: str | None = None) -> InputCache:
        """Build (if missing, stale or corrupt) and open the cache. ``table`` / ``checksum``: the dataset's,
        if loaded."""
        if checksum is None:
            checksum = load_manifest(self.dataset_dir)["checksum"]
        clean_stale_temporaries(self.root)  # folders of builds that were killed midway
        if self.is_current(checksum):
            try:
                return self.open()
            except DatasetError as e:
                import sys

                print(f"[forscene-bench] {e}: rebuilding it", file=sys.stderr, flush=True)
        if table is None:
            table = load_pushes(self.dataset_dir)
        self._build(table, checksum)
        return self.open()

    def open(self) -> InputCache:
        """Open the built cache; a DatasetError naming the folder (delete it to rebuild) if it is corrupt."""
        index = self._read_index(self.path)
        if index is None:
            raise DatasetError(f"{self.path}: no readable input cache here (index.json missing or corrupt; "
                               "ensure() builds it, or delete the folder)")
        h, w = self.size
        images = index.get("images")
        if not (isinstance(images, list) and all(isinstance(p, str) for p in images)):
            raise DatasetError(f"{self.path}/index.json: corrupt input cache (no image list); delete the folder "
                               "to rebuild it")
        arrays = {}
        for name, dtype, shape in (("rgb.npy", np.uint8, (len(images), h, w, 3)),
                                   ("depth.npy", np.uint16, (len(images), h, w))):
            path = self.path / name
            try:
                array = np.load(path, mmap_mode="r", allow_pickle=False)  # (N, H, W, 3) uint8 / (N, H, W) uint16
            except (OSError, ValueError, EOFError) as e:  # missing, truncated, garbage, a pickle
                raise DatasetError(f"{path}: corrupt input cache ({str(e).splitlines()[0][:120] or type(e).__name__}); "
                                   "delete the folder to rebuild it") from None
            if array.dtype != dtype or array.shape != shape:
                raise DatasetError(f"{path}: corrupt input cache ({array.dtype} {array.shape}, expected "
                                   f"{np.dtype(dtype)} {shape}); delete the folder to rebuild it")
            arrays[name] = array
        self.rgb, self.depth = arrays["rgb.npy"], arrays["depth.npy"]
        self.image_index = {p: i for i, p in enumerate(images)}
        return self

    def _build(self, table, checksum: str) -> None:
        images = table.drop_duplicates("rgb_path")[["rgb_path", "depth_path", "image_height", "image_width"]]
        images = images.sort_values("rgb_path").reset_index(drop=True)
        h, w = self.size
        n = len(images)
        readers = {"rgb_path": (read_rgb, resize_rgb), "depth_path": (read_depth, resize_depth)}
        stamps: dict[str, list[int] | None] = {}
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
                    stamps[row[name]] = self._stamp(row[name])  # before the read: a later change makes it stale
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
                "depth_images": images["depth_path"].tolist(),
                "stamps": {k: stamps[k] for k in sorted(stamps)}})  # [bytes, mtime ns] of every source image
