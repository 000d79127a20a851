"""Model inputs: a cache of decoded, resized images and a LightningDataModule over a dataset's splits.

What a model sees (paper, "Model architecture"; REFERENCE.md):

* ``batch["image"]`` (B, 4|5, H, W) float32: RGB normalised with the ImageNet mean / std, then the mask
  channel M (the query object's 2D box, Gaussian-blurred, sigma ``force_image.MASK_SIGMA_PX`` = 10 px at
  source resolution, values in [0, 1]), then for the ``_depth`` models the depth channel
  ``(clip(d, 0, 8 m) / 8 m - 0.5) / 0.25`` with invalid depth (0) kept at 0 m;
* ``batch["force_image"]`` (B, 3, H, W) float32 in [0, 1]: the Gaussian blob (sigma 5 px at source
  resolution) at the impact pixel, coloured by the force colour wheel (``benchmark.inputs.force_image``).

Decoding never happens in the training loop. :class:`InputCache` decodes every scene image once per input
resolution into memory-mapped ``.npy`` arrays under ``<dataset>/cache/<H>x<W>/`` (RGB uint8 resized with
``cv2.INTER_AREA``, depth uint16 millimetres resized with ``cv2.INTER_NEAREST`` so invalid pixels stay 0),
built in a temporary folder and renamed into place, with ``index.json`` recording the dataset checksum; a
cache whose checksum differs from the manifest's is rebuilt. A loader batch is a fancy index into the memmaps
(:meth:`PushSplit.__getitems__`, no per-sample Python work); force images and masks are then made for the
whole batch at once on the batch's device, after transfer (:func:`make_model_inputs`, called from
:meth:`ForSceneDataModule.on_after_batch_transfer`), so they cost neither disk nor loader time.
"""

from __future__ import annotations

import json
import os
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch

from benchmark.data.build import LABEL_COLUMNS, load_manifest, load_pushes
from benchmark.errors import DatasetError
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH, STOP
from benchmark.inputs.force_image import FORCE_SIGMA_PX, box_masks_torch, force_images_torch

CACHE_FORMAT = "forscene-input-cache/1"
IMAGENET_MEAN = (0.485, 0.456, 0.406)  # RGB normalisation of the image tower input (torchvision's)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEPTH_MAX_M = 8.0  # depth is clamped at 8 m (REFERENCE.md, SUN RGB-D) before scaling to [0, 1]
DEPTH_CENTRE, DEPTH_SCALE = 0.5, 0.25  # depth channel = (d / 8 m - centre) / scale
SPLITS = ("train", "val", "test")


def as_size(size) -> tuple[int, int]:
    """``64`` or ``(64, 96)`` or ``[64, 96]`` -> ``(H, W)`` positive ints."""
    if isinstance(size, (int, np.integer)):
        size = (int(size), int(size))
    h, w = (int(s) for s in size)
    if h < 1 or w < 1:
        raise ValueError(f"input size must be positive, got {size!r}")
    return h, w


# --------------------------------------------------------------------------------------------- decoding


def read_rgb(path: Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB; DatasetError naming the file if it cannot be decoded."""
    import cv2

    data = np.fromfile(path, dtype=np.uint8) if path.is_file() else None
    if data is None:
        raise DatasetError(f"{path}: image file missing")
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise DatasetError(f"{path}: cannot decode image (corrupt file or not an image)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth(path: Path) -> np.ndarray:
    """A depth PNG as (H, W) uint16 millimetres; DatasetError naming the file if it cannot be decoded."""
    import cv2

    data = np.fromfile(path, dtype=np.uint8) if path.is_file() else None
    if data is None:
        raise DatasetError(f"{path}: depth file missing")
    depth = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if depth is None or depth.ndim != 2 or depth.dtype != np.uint16:
        raise DatasetError(f"{path}: cannot decode a single-channel uint16 depth PNG (corrupt file?)")
    return depth


# ------------------------------------------------------------------------------------------- the cache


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

    def ensure(self, table=None, checksum: str | None = None) -> "InputCache":
        """Build (if missing or stale) and open the cache. ``table`` / ``checksum``: the dataset's, if loaded."""
        if checksum is None:
            checksum = load_manifest(self.dataset_dir)["checksum"]
        if not self.is_current(checksum):
            if table is None:
                table = load_pushes(self.dataset_dir)
            self._build(table, checksum)
        return self.open()

    def open(self) -> "InputCache":
        index = self._read_index(self.path)
        if index is None:
            raise DatasetError(f"{self.path}: no input cache here (call ensure() first)")
        self.rgb = np.load(self.path / "rgb.npy", mmap_mode="r")  # (N, H, W, 3) uint8
        self.depth = np.load(self.path / "depth.npy", mmap_mode="r")  # (N, H, W) uint16 mm
        self.image_index = {p: i for i, p in enumerate(index["images"])}
        return self

    def _build(self, table, checksum: str) -> None:
        import cv2

        images = table.drop_duplicates("rgb_path")[["rgb_path", "depth_path", "image_height", "image_width"]]
        images = images.sort_values("rgb_path").reset_index(drop=True)
        h, w = self.size
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / f".tmp-{h}x{w}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        try:
            n = len(images)
            arrays = {  # written in place by the decoding threads
                "rgb_path": np.lib.format.open_memmap(tmp / "rgb.npy", mode="w+", dtype=np.uint8, shape=(n, h, w, 3)),
                "depth_path": np.lib.format.open_memmap(tmp / "depth.npy", mode="w+", dtype=np.uint16, shape=(n, h, w)),
            }
            readers = {"rgb_path": (read_rgb, cv2.INTER_AREA), "depth_path": (read_depth, cv2.INTER_NEAREST)}

            def one(i: int) -> None:
                row = images.iloc[i]
                src = (int(row.image_height), int(row.image_width))
                for name, (reader, interp) in readers.items():
                    path = self.dataset_dir / row[name]
                    image = reader(path)
                    if image.shape[:2] != src:
                        raise DatasetError(
                            f"{path}: image is {image.shape[1]}x{image.shape[0]} but the push table says "
                            f"{src[1]}x{src[0]} (fields image_width, image_height)")
                    arrays[name][i] = cv2.resize(image, (w, h), interpolation=interp)

            with ThreadPoolExecutor(self.workers) as pool:
                list(pool.map(one, range(n)))
            for array in arrays.values():
                array.flush()
            arrays.clear()  # close the memmaps before the folder is renamed
            index = {"format": CACHE_FORMAT, "dataset_checksum": checksum, "size": [h, w],
                     "rgb_resize": "cv2.INTER_AREA", "depth_resize": "cv2.INTER_NEAREST", "depth_unit": "mm",
                     "images": images["rgb_path"].tolist(), "depth_images": images["depth_path"].tolist()}
            (tmp / "index.json").write_text(json.dumps(index, indent=1))
            if self.path.exists():  # stale: move it aside, then swap in the new one
                old = self.root / f".old-{h}x{w}-{os.getpid()}"
                os.replace(self.path, old)
                shutil.rmtree(old, ignore_errors=True)
            try:
                os.replace(tmp, self.path)
            except OSError:  # another process put a cache in place meanwhile: keep it if it is current
                if not self.is_current(checksum):
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


# --------------------------------------------------------------------------------------- one split


class PushSplit(torch.utils.data.Dataset):
    """The pushes of one split over a cache. Indexing a list of rows returns a whole raw batch at once.

    A raw batch (dict of CPU tensors): ``rgb`` (B, H, W, 3) uint8, ``depth`` (B, H, W) int32 mm (only with
    ``depth=True``), ``box`` (B, 4) float32 source pixels, ``impact`` (B, 2) float32 (u, v) source pixels,
    ``azimuth`` / ``level`` / ``n_levels`` (B,) float32, ``src_hw`` (B, 2) int64, ``labels`` (B, 6) int64,
    ``row`` (B,) int64: the row in :attr:`table`.
    """

    def __init__(self, table, cache: InputCache, depth: bool, hflip_seed: int | None = None):
        self.table = table.reset_index(drop=True)
        self.cache, self.depth = cache, depth
        # mirror augmentation (training only): None = off; else the seed of the per-sample coin flips
        self.rng = None if hflip_seed is None else np.random.default_rng(hflip_seed)
        t = self.table
        missing = sorted(set(t["rgb_path"]) - set(cache.image_index))
        if missing:
            raise DatasetError(f"{cache.path}: input cache lacks {len(missing)} images, e.g. {missing[:3]}; "
                               "delete the cache folder to rebuild it")
        self.image = t["rgb_path"].map(cache.image_index).to_numpy(np.int64)  # (N,)
        self.box = t[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy(np.float32)  # (N, 4)
        self.impact = t[["impact_u", "impact_v"]].to_numpy(np.float32)  # (N, 2)
        self.azimuth = t["azimuth_deg"].to_numpy(np.float32)
        self.level = t["level"].to_numpy(np.float32)
        self.n_levels = t["n_levels"].to_numpy(np.float32)
        self.src_hw = t[["image_height", "image_width"]].to_numpy(np.int64)  # (N, 2)
        self.labels = t[LABEL_COLUMNS].to_numpy(np.int64)  # (N, 6)

    def __len__(self) -> int:
        return len(self.table)

    def __getitems__(self, rows) -> dict[str, torch.Tensor]:
        rows = np.asarray(rows, dtype=np.int64)
        images = self.image[rows]
        order = np.argsort(images, kind="stable")  # memmap reads in file order
        rgb = np.empty((len(rows),) + self.cache.rgb.shape[1:], dtype=np.uint8)
        rgb[order] = self.cache.rgb[images[order]]
        batch = {
            "rgb": torch.from_numpy(rgb),
            "box": torch.from_numpy(self.box[rows]),
            "impact": torch.from_numpy(self.impact[rows]),
            "azimuth": torch.from_numpy(self.azimuth[rows]),
            "level": torch.from_numpy(self.level[rows]),
            "n_levels": torch.from_numpy(self.n_levels[rows]),
            "src_hw": torch.from_numpy(self.src_hw[rows]),
            "labels": torch.from_numpy(self.labels[rows]),
            "row": torch.from_numpy(rows),
        }
        if self.depth:
            depth = np.empty((len(rows),) + self.cache.depth.shape[1:], dtype=np.uint16)
            depth[order] = self.cache.depth[images[order]]
            batch["depth"] = torch.from_numpy(depth.astype(np.int32))  # torch has no uint16 arithmetic
        if self.rng is not None:
            mirror_(batch, torch.from_numpy(self.rng.random(len(rows)) < 0.5))
        return batch

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([i]).items()}


# direction class -> its mirror image under x -> -x: azimuth phi -> 180 - phi (0 right <-> 4 left, 2 away and
# 6 toward stay), the same for the downward ring, down and stop stay
MIRRORED_CLASS = np.array([(4 - k) % 8 for k in range(8)] + [8 + (4 - k) % 8 for k in range(8)] + [16, STOP])


def mirror_(batch: dict[str, torch.Tensor], flip: torch.Tensor) -> None:
    """Mirror the rows ``flip`` (B,) bool of a raw batch left-right, in place: the image (and depth), the box,
    the impact pixel, the force azimuth (phi -> 180 - phi) and the labels (x -> -x).

    The mirrored push is the same physics seen in a mirror: with a camera whose principal point is centred
    (the procedural renderer's; SUN RGB-D's nearly) the image of the world reflected in the camera's x = 0
    plane is the image flipped, and rigid-body physics under gravity along -z is symmetric under x -> -x.
    """
    if not bool(flip.any()):
        return
    width = batch["src_hw"][flip, 1].to(torch.float32)  # (F,) source widths
    batch["rgb"][flip] = batch["rgb"][flip].flip(2)  # (F, H, W, 3) along W
    if "depth" in batch:
        batch["depth"][flip] = batch["depth"][flip].flip(2)
    box = batch["box"][flip]
    batch["box"][flip] = torch.stack([width - box[:, 2], box[:, 1], width - box[:, 0], box[:, 3]], dim=1)
    batch["impact"][flip, 0] = width - 1 - batch["impact"][flip, 0]  # pixel u -> W - 1 - u
    batch["azimuth"][flip] = torch.remainder(180.0 - batch["azimuth"][flip], 360.0)
    batch["labels"][flip] = torch.from_numpy(MIRRORED_CLASS)[batch["labels"][flip]]


def _keep_batch(batch):  # PushSplit.__getitems__ already returns the collated batch
    return batch


# ------------------------------------------------------------------------------------ batch -> model input


def force_sigma_source_px(src_hw: tuple[int, int], out_hw: tuple[int, int], min_out_px: float = 0.0) -> float:
    """The force blob's sigma in source pixels: REFERENCE.md's 5 px, widened if asked so that it is at least
    ``min_out_px`` output pixels along both axes (0: never widened)."""
    scale = max(src_hw[0] / out_hw[0], src_hw[1] / out_hw[1])  # source px per output px, coarser axis
    return max(FORCE_SIGMA_PX, min_out_px * scale)


def make_model_inputs(raw: dict[str, torch.Tensor], depth: bool, force_sigma_min_px: float = 0.0) -> dict[str, torch.Tensor]:
    """A raw batch (see :class:`PushSplit`) -> the model batch, on the raw batch's device, vectorised.

    Returns ``image`` (B, 4|5, H, W), ``force_image`` (B, 3, H, W), and passes ``labels`` / ``row`` through.
    Force images and masks are rendered per distinct source size in the batch (one group when all images
    share a sensor). ``force_sigma_min_px``: the smallest blob sigma in *output* pixels (see
    :func:`force_sigma_source_px`); 0 keeps REFERENCE.md's 5 source pixels at every input size.
    """
    rgb = raw["rgb"]  # (B, H, W, 3) uint8
    device = rgb.device
    b, h, w = rgb.shape[:3]
    mean = torch.tensor(IMAGENET_MEAN, device=device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=device).view(1, 3, 1, 1)
    x = (rgb.permute(0, 3, 1, 2).float() / 255.0 - mean) / std  # (B, 3, H, W)
    mask = torch.empty(b, 1, h, w, device=device)
    force = torch.empty(b, 3, h, w, device=device)
    src_hw = raw["src_hw"]
    sizes = torch.unique(src_hw, dim=0)
    for size in sizes:
        sel = (src_hw == size).all(dim=1) if len(sizes) > 1 else slice(None)
        src = (int(size[0]), int(size[1]))
        mask[sel] = box_masks_torch(raw["box"][sel], src, (h, w), device=device)
        impact = raw["impact"][sel]
        sigma = force_sigma_source_px(src, (h, w), force_sigma_min_px)
        force[sel] = force_images_torch(impact[:, 0], impact[:, 1], raw["azimuth"][sel], raw["level"][sel],
                                        raw["n_levels"][sel], src, (h, w), sigma_px=sigma, device=device)
    channels = [x, mask]
    if depth:
        d = raw["depth"].float().div(1000.0).clamp(0.0, DEPTH_MAX_M) / DEPTH_MAX_M  # (B, H, W) in [0, 1]
        channels.append(((d - DEPTH_CENTRE) / DEPTH_SCALE).unsqueeze(1))
    out = {"image": torch.cat(channels, dim=1), "force_image": force}  # (B, C, H, W), (B, 3, H, W)
    for key in ("labels", "row"):
        if key in raw:
            out[key] = raw[key]
    return out


def class_weights(labels: np.ndarray, power: float = 1.0) -> np.ndarray:
    """The paper's q_t: (6, 18) float32, ``q[t, c]`` the inverse frequency of class c at step t (training).

    ``q[t, c] = (1 / f[t, c]) ** power / Z_t``, with ``f`` the share of training sequences whose step t is c
    and ``Z_t`` chosen so that the mean weight over the training sequences is 1 at every step (the loss keeps
    the scale of a plain cross entropy). ``power`` 1 is the paper's inverse frequency; 0 weighs all classes
    alike. A class never seen at step t in training gets the largest weight of the seen classes at that step
    (as rare as the rarest seen one): it never occurs as a training target, so this only matters for the
    validation loss, which stays finite.
    """
    labels = np.asarray(labels, dtype=np.int64).reshape(-1, SEQUENCE_LENGTH)
    q = np.zeros((SEQUENCE_LENGTH, NUM_CLASSES), dtype=np.float64)
    for t in range(SEQUENCE_LENGTH):
        counts = np.bincount(labels[:, t], minlength=NUM_CLASSES).astype(np.float64)
        seen = counts > 0
        if not seen.any():
            q[t] = 1.0
            continue
        freq = counts / counts.sum()
        w = np.zeros(NUM_CLASSES)
        w[seen] = freq[seen] ** -power
        w /= (freq * w).sum()  # mean weight over the training sequences = 1
        w[~seen] = w[seen].max()
        q[t] = w
    return q.astype(np.float32)


# ------------------------------------------------------------------------------------- the data module


@dataclass
class InputConfig:
    size: tuple[int, int] = (64, 64)  # model input (H, W) in pixels
    depth: bool = False  # deliver the depth channel (the _depth models)
    batch_size: int = 64  # training batch
    eval_batch_size: int = 128  # validation / test batch (no gradients: larger is fine)
    num_workers: int = 0  # loader processes; 0: in the training process (memmap reads are cheap)
    force_sigma_min_px: float = 0.0  # widen the force blob to at least this sigma in input px (0: never)
    hflip: bool = False  # mirror a random half of each training batch (see mirror_); the paper: no augmentation
    train_limit: int | None = None  # use only the first N training pushes (overfitting tests)
    seed: int = 0  # shuffling seed


class ForSceneDataModule(pl.LightningDataModule):
    """Splits, cache and batches of one dataset folder (system apart from model: no model knowledge here)."""

    def __init__(self, data_dir, config: InputConfig = InputConfig(), cache_root=None):
        super().__init__()
        self.data_dir = Path(data_dir)
        self.config = config
        self.cache_root = cache_root
        self.manifest: dict | None = None
        self.table = None
        self.splits: dict[str, PushSplit] = {}
        self.cache: InputCache | None = None

    # -- set-up
    def prepare_data(self) -> None:
        self.manifest = load_manifest(self.data_dir)
        InputCache(self.data_dir, self.config.size, self.cache_root).ensure(checksum=self.manifest["checksum"])

    def setup(self, stage: str | None = None) -> None:
        if self.splits:
            return
        self.manifest = self.manifest or load_manifest(self.data_dir)
        self.table = load_pushes(self.data_dir)
        self.cache = InputCache(self.data_dir, self.config.size, self.cache_root)
        self.cache.ensure(self.table, self.manifest["checksum"])
        for split in SPLITS:
            part = self.table[self.table["split"] == split]
            if split == "train" and self.config.train_limit is not None:
                part = part.iloc[: self.config.train_limit]
            if len(part) == 0:
                raise DatasetError(f"{self.data_dir}: the {split} split has no pushes (a dataset this small "
                                   "cannot be trained and evaluated; build more scenes)")
            hflip_seed = self.config.seed if split == "train" and self.config.hflip else None
            self.splits[split] = PushSplit(part, self.cache, self.config.depth, hflip_seed)

    @property
    def checksum(self) -> str:
        return (self.manifest or load_manifest(self.data_dir))["checksum"]

    def train_labels(self) -> np.ndarray:
        return self.splits["train"].labels

    def class_weights(self, power: float = 1.0) -> np.ndarray:
        return class_weights(self.train_labels(), power)

    # -- loaders
    def _loader(self, split: str, shuffle: bool) -> torch.utils.data.DataLoader:
        c = self.config
        generator = torch.Generator().manual_seed(c.seed) if shuffle else None
        return torch.utils.data.DataLoader(
            self.splits[split], batch_size=c.batch_size if shuffle else c.eval_batch_size, shuffle=shuffle,
            generator=generator, collate_fn=_keep_batch, num_workers=c.num_workers,
            persistent_workers=c.num_workers > 0, drop_last=shuffle and len(self.splits[split]) > c.batch_size,
        )

    def train_dataloader(self):
        return self._loader("train", shuffle=True)

    def val_dataloader(self):
        return self._loader("val", shuffle=False)

    def test_dataloader(self):
        return self._loader("test", shuffle=False)

    def predict_dataloader(self):
        return self.test_dataloader()

    def on_after_batch_transfer(self, batch, dataloader_idx: int):
        return make_model_inputs(batch, self.config.depth, self.config.force_sigma_min_px)  # on device, whole batch
