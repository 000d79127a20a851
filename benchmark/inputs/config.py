"""The input settings of a run: what the data module delivers and in what batches (no torch here).

:class:`InputConfig` is read by :class:`benchmark.inputs.datamodule.ForSceneDataModule` and held, as the
``input`` field, by the run config (:class:`benchmark.train.config.RunConfig`), whose flat keys
``input_size``, ``batch_size``, ``eval_batch_size``, ``num_workers``, ``force_sigma_min_px``, ``hflip``,
``eval_mirror``, ``train_splits``, ``held_out``, ``depth`` (the field ``depth_source``), ``depth_model`` and ``seed`` are these
fields (``FLAT_KEYS``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from benchmark.data.format import SPLITS
from benchmark.errors import ConfigError, DatasetError


@dataclass
class InputConfig:
    size: int | tuple[int, int] = (64, 64)  # model input (H, W) in pixels, or one int for a square (as_size)
    depth: bool = False  # deliver the depth channel (the _depth models; a run sets it from the model's contract)
    batch_size: int = 64  # training batch (per process)
    eval_batch_size: int = 128  # validation / test batch (no gradients: larger is fine)
    num_workers: int = 0  # loader processes; 0: in the training process (memmap reads are cheap)
    force_sigma_min_px: float = 0.0  # widen the force blob to at least this sigma in input px (0: never)
    hflip: bool = False  # mirror a random half of each training batch (see inputs.batch.mirror_); paper: none
    eval_mirror: bool = False  # validation / test / predict batches also carry their mirror image ("mirrored"),
    #    and the recipe decodes the mean of the two softmaxes (the mirror's classes mapped back); paper: none
    train_splits: list = field(default_factory=lambda: ["train"])  # the splits trained on (paper: train + val)
    train_limit: int | None = None  # use only the first N training pushes (overfitting tests)
    held_out: str | None = None  # a category left out of training and validation (the paper's Table 2); None: none
    depth_source: str = "sensor"  # depth of the _depth models: "sensor" (the dataset's) | "predicted" (benchmark.depth)
    depth_model: str | None = None  # with "predicted": the depth run id; None: the newest finished one on the dataset
    seed: int = 0  # seed of the per-epoch shuffle and mirror coin flips (the run's seed)


# run-config key -> InputConfig field (the run config's flat names, kept for profiles, --set and MLflow params)
FLAT_KEYS = {"input_size": "size", "batch_size": "batch_size", "eval_batch_size": "eval_batch_size",
             "num_workers": "num_workers", "force_sigma_min_px": "force_sigma_min_px", "hflip": "hflip",
             "eval_mirror": "eval_mirror", "train_splits": "train_splits", "held_out": "held_out", "depth": "depth_source",
             "depth_model": "depth_model"}


def seen_pushes(table, held_out: str | None):
    """``table`` without the pushes whose pushed object's category is exactly ``held_out`` (``sofa_chair`` is
    not ``chair``; the images and the other objects stay). ``None``: the whole table. ValueError when no push of
    ``table`` has that category (a misspelt name would otherwise hold nothing out)."""

    if held_out is None:
        return table
    if not (table["category"] == held_out).any():
        raise ConfigError(f"held_out: no push of category {held_out!r} in the table; "
                         f"categories: {', '.join(sorted(set(table['category'])))}")
    return table[table["category"] != held_out]


def split_tables(table, config: InputConfig, where="the dataset", need=SPLITS) -> dict:
    """The one split rule: ``{"train", "val", "test"}`` -> the pushes of ``table`` each uses. Training is the
    config's ``train_splits`` (the paper's protocol: train + val), cut to its first ``train_limit`` pushes;
    validation is ``val``; both leave out ``held_out``'s pushes (:func:`seen_pushes`); the test keeps every test
    push. DatasetError naming ``where`` and the split when a split of ``need`` has no push (a dataset too small
    to train and evaluate on), ConfigError for an unknown ``held_out``."""

    seen = seen_pushes(table, config.held_out)
    train = seen[seen["split"].isin(config.train_splits)]
    if config.train_limit is not None:
        train = train.iloc[: config.train_limit]
    out = {"train": train, "val": seen[seen["split"] == "val"], "test": table[table["split"] == "test"]}
    for split in need:
        if len(out[split]) == 0:
            what = f"the {split} split" + (f" ({'+'.join(config.train_splits)})" if split == "train" else "")
            raise DatasetError(f"{where}: {what} has no pushes" + (f" outside held_out={config.held_out!r}"
                               if config.held_out is not None and split != "test" else "")
                               + "; build a dataset with more scenes (`forscene-bench data build --scenes N`, N >= 3)")
    return {k: v.reset_index(drop=True) for k, v in out.items()}


def as_size(size) -> tuple[int, int]:
    """``64`` or ``(64, 96)`` or ``[64, 96]`` -> ``(H, W)`` positive ints."""
    import numbers

    if isinstance(size, numbers.Integral):
        size = (int(size), int(size))
    h, w = (int(s) for s in size)
    if h < 1 or w < 1:
        raise ValueError(f"input size must be positive, got {size!r}")
    return h, w
