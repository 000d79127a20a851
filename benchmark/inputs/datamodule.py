"""Model inputs over a dataset's splits: the pushes of a split, its batches, and the LightningDataModule.

Decoding never happens in the training loop: :class:`benchmark.inputs.cache.InputCache` holds every image
decoded and resized once, as memory maps. A loader batch is a fancy index into them (:meth:`PushSplit.__getitems__`,
no per-sample Python work) handed to :func:`benchmark.inputs.batch.raw_batch`; force images and masks are then
made for the whole batch on the batch's device, after transfer (:meth:`ForSceneDataModule.on_after_batch_transfer`).

Which rows make a batch is decided by :class:`EpochBatches`, a batch sampler whose plan for an epoch is a pure
function of (seed, epoch): the training order is a permutation drawn from ``default_rng([seed, epoch])`` and
the mirror coin flips (``hflip``) come from the same generator, so nothing depends on how many batches an
earlier process drew. The data module's ``state_dict`` records the epoch and the number of training batches
the loop has finished in it; a run resumed from a checkpoint (mid-epoch included) skips those and continues
with exactly the batches, and flips, of the uninterrupted run. On several processes each one takes every
``world_size``-th batch of the same plan (the evaluation splits: every ``world_size``-th row, padded to equal
counts with repeats that the metrics drop by row), so the data module shards itself (the Trainer is built with
``use_distributed_sampler=False``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch

from benchmark.data.format import (
    LABEL_COLUMNS,
    SPLITS,
    impulse_magnitude,
    load_manifest,
    load_pushes,
)
from benchmark.errors import ConfigError, DatasetError
from benchmark.inputs.batch import (  # noqa: F401  (re-exported: the names a model input is made with)
    IMAGENET_MEAN,
    IMAGENET_STD,
    MIRRORED_CLASS,
    make_model_inputs,
    mirror_,
    mirrored_model_inputs,
    raw_batch,
)
from benchmark.inputs.cache import InputCache
from benchmark.inputs.config import InputConfig, as_size, seen_pushes, split_tables  # noqa: F401  (re-exported)
from benchmark.inputs.sampler import EpochBatches  # noqa: F401  (re-exported: the loaders' batch sampler)
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH
from benchmark.scenes.categories import PUSHED_CATEGORIES

# --------------------------------------------------------------------------------------- one split


class PushSplit(torch.utils.data.Dataset):
    """The pushes of one split over a cache. Indexing a list of rows returns a whole raw batch at once.

    ``__getitems__(rows)``: ``rows`` a list of row numbers, or a (B, 2) array of (row, mirror) pairs as
    :class:`EpochBatches` yields them; the raw batch is :func:`benchmark.inputs.batch.raw_batch`'s, with
    ``labels``, ``velocities``, ``category`` and ``row`` (the row in :attr:`table`).
    """

    def __init__(self, table, cache: InputCache, depth: bool):
        self.table = table.reset_index(drop=True)
        self.cache, self.depth = cache, depth
        t = self.table
        missing = sorted(set(t["rgb_path"]) - set(cache.image_index))
        if missing:
            raise DatasetError(f"{cache.path}: input cache lacks {len(missing)} images, e.g. {missing[:3]}; "
                               "delete the cache folder to rebuild it")
        self.image = t["rgb_path"].map(cache.image_index).to_numpy(np.int64)  # (N,)
        self.box = t[["box_x0", "box_y0", "box_x1", "box_y1"]].to_numpy(np.float32)  # (N, 4)
        self.impact = t[["impact_u", "impact_v"]].to_numpy(np.float32)  # (N, 2)
        self.azimuth = t["azimuth_deg"].to_numpy(np.float32)
        self.impulse = impulse_magnitude(t).astype(np.float32)  # (N,) |J|, N s
        self.src_hw = t[["image_height", "image_width"]].to_numpy(np.int64)  # (N, 2)
        self.labels = t[LABEL_COLUMNS].to_numpy(np.int64)  # (N, 6)
        self.velocities = np.array(t["velocities"].tolist(), dtype=np.float32).reshape(len(t), SEQUENCE_LENGTH, 3)  # (N, 6, 3) m/s
        index = {name: i for i, name in enumerate(PUSHED_CATEGORIES)}
        self.category = np.array([index.get(c, -1) for c in t["category"]], dtype=np.int64)  # (N,), -1: unknown

    def __len__(self) -> int:
        return len(self.table)

    def __getitems__(self, rows) -> dict[str, torch.Tensor]:
        rows = np.asarray(rows, dtype=np.int64)
        mirror = None
        if rows.ndim == 2:  # (row, mirror) pairs
            rows, mirror = rows[:, 0], rows[:, 1].astype(bool)
        images = self.image[rows]
        order = np.argsort(images, kind="stable")  # memmap reads in file order
        rgb = np.empty((len(rows),) + self.cache.rgb.shape[1:], dtype=np.uint8)
        rgb[order] = self.cache.rgb[images[order]]
        depth = None
        if self.depth:
            depth = np.empty((len(rows),) + self.cache.depth.shape[1:], dtype=np.uint16)
            depth[order] = self.cache.depth[images[order]]
        return raw_batch(rgb, self.box[rows], self.impact[rows], self.azimuth[rows], self.impulse[rows],
                         self.src_hw[rows], depth=depth, labels=self.labels[rows], rows=rows,
                         mirror=mirror, velocities=self.velocities[rows], category=self.category[rows])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[0] for k, v in self.__getitems__([i]).items()}


def _keep_batch(batch):  # PushSplit.__getitems__ already returns the collated batch
    return batch


# ------------------------------------------------------------------------------------- batches of a split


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


class ForSceneDataModule(pl.LightningDataModule):
    """Splits, cache and batches of one dataset folder (system apart from model: no model knowledge here).

    Its ``state_dict`` (saved in every checkpoint by Lightning) is the training position: ``epoch`` and
    ``batches_done`` (training batches the loop has finished in that epoch); ``load_state_dict`` makes the next
    training loader continue from there (see :class:`EpochBatches`).
    """

    def __init__(self, data_dir, config: InputConfig | None = None, cache_root=None, depth_run=None):
        super().__init__()
        self.data_dir = Path(data_dir)
        self.config = config if config is not None else InputConfig()
        self.cache_root = cache_root
        self.depth_run = depth_run  # config.depth_source "predicted": a benchmark.depth.predicted.DepthRun
        self.manifest: dict | None = None
        self.table = None
        self.splits: dict[str, PushSplit] = {}
        self.cache: InputCache | None = None
        self.train_batches: EpochBatches | None = None  # the training loader's batch sampler, once made
        self._resume: dict | None = None  # a loaded training position, applied to the next training loader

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
        if self.config.depth and self.config.depth_source == "predicted":  # the depth run's, in place of the sensor's
            self.cache = self._predicted_depth_cache()
        tables = split_tables(self.table, self.config, str(self.data_dir))  # the one split rule
        self.splits = {split: PushSplit(tables[split], self.cache, self.config.depth) for split in SPLITS}

    def _predicted_depth_cache(self):
        """The opened input cache with a depth run's predicted depth (uint16 mm, the same size) as its ``depth``:
        the depth run handed down by whoever started the run (``benchmark.depth.predicted.DepthRun``) makes it."""

        run = self.depth_run
        if run is None:
            raise ConfigError("depth=predicted: the data module was given no depth run (resolve one with "
                              "benchmark.depth.predicted.resolve_depth_run; `forscene-bench run` does)")
        if run.dataset_checksum != self.manifest["checksum"]:
            raise ConfigError(f"depth_model {run.run_id} was trained on another dataset (checksum "
                              f"{run.dataset_checksum[:12]}, {self.data_dir} is {self.manifest['checksum'][:12]})")
        return run.predicted_cache(self.cache, self.data_dir, self.cache_root)

    @property
    def checksum(self) -> str:
        return (self.manifest or load_manifest(self.data_dir))["checksum"]

    def train_labels(self) -> np.ndarray:
        return self.splits["train"].labels

    def class_weights(self, power: float = 1.0) -> np.ndarray:
        return class_weights(self.train_labels(), power)

    # -- the training position (checkpointed)
    def state_dict(self) -> dict:
        trainer = self._trainer_or_none()
        if self.train_batches is None or trainer is None:
            return {}
        done = int(trainer.fit_loop.epoch_loop.batch_progress.current.processed)  # finished in this epoch
        return {"epoch": self.train_batches.epoch, "batches_done": done}

    def load_state_dict(self, state: dict) -> None:
        self._resume = dict(state) if state else None

    def _trainer_or_none(self):
        try:
            return self.trainer
        except RuntimeError:  # not attached to a Trainer
            return None

    # -- loaders
    def _shard(self) -> tuple[int, int]:
        trainer = self._trainer_or_none()
        return (0, 1) if trainer is None else (int(trainer.global_rank), int(trainer.world_size))

    def _loader(self, split: str, train: bool) -> torch.utils.data.DataLoader:
        c = self.config
        rank, world = self._shard()
        batches = EpochBatches(len(self.splits[split]), c.batch_size if train else c.eval_batch_size, shuffle=train,
                               seed=c.seed, mirror=train and c.hflip, rank=rank, world_size=world)
        if train:
            if self._resume:
                batches.resume(self._resume["epoch"], self._resume["batches_done"])
                self._resume = None
            self.train_batches = batches
        return torch.utils.data.DataLoader(
            self.splits[split], batch_sampler=batches, collate_fn=_keep_batch, num_workers=c.num_workers,
            persistent_workers=c.num_workers > 0,
            generator=torch.Generator().manual_seed(c.seed),  # worker base seeds: never the global torch RNG
        )

    def train_dataloader(self):
        return self._loader("train", train=True)

    def val_dataloader(self):
        return self._loader("val", train=False)

    def test_dataloader(self):
        return self._loader("test", train=False)

    def predict_dataloader(self):
        return self.test_dataloader()

    def on_after_batch_transfer(self, batch, dataloader_idx: int):
        out = make_model_inputs(batch, self.config.depth, self.config.force_sigma_min_px)  # on device, whole batch
        trainer = self._trainer_or_none()
        if self.config.eval_mirror and not (trainer is not None and trainer.training):  # validation, test, predict
            out["mirrored"] = mirrored_model_inputs(batch, self.config.depth, self.config.force_sigma_min_px)
        return out
