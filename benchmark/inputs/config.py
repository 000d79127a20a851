"""The input settings of a run: what the data module delivers and in what batches (no torch here).

:class:`InputConfig` is read by :class:`benchmark.inputs.datamodule.ForSceneDataModule` and held, as the
``input`` field, by the run config (:class:`benchmark.train.config.RunConfig`), whose flat keys
``input_size``, ``batch_size``, ``eval_batch_size``, ``num_workers``, ``force_sigma_min_px``, ``hflip``,
``train_splits`` and ``seed`` are these fields (``FLAT_KEYS``).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class InputConfig:
    size: int | tuple[int, int] = (64, 64)  # model input (H, W) in pixels, or one int for a square (as_size)
    depth: bool = False  # deliver the depth channel (the _depth models; a run sets it from the model's contract)
    batch_size: int = 64  # training batch (per process)
    eval_batch_size: int = 128  # validation / test batch (no gradients: larger is fine)
    num_workers: int = 0  # loader processes; 0: in the training process (memmap reads are cheap)
    force_sigma_min_px: float = 0.0  # widen the force blob to at least this sigma in input px (0: never)
    hflip: bool = False  # mirror a random half of each training batch (see inputs.batch.mirror_); paper: none
    train_splits: list = field(default_factory=lambda: ["train"])  # the splits trained on (paper: train + val)
    train_limit: int | None = None  # use only the first N training pushes (overfitting tests)
    seed: int = 0  # seed of the per-epoch shuffle and mirror coin flips (the run's seed)


# run-config key -> InputConfig field (the run config's flat names, kept for profiles, --set and MLflow params)
FLAT_KEYS = {"input_size": "size", "batch_size": "batch_size", "eval_batch_size": "eval_batch_size",
             "num_workers": "num_workers", "force_sigma_min_px": "force_sigma_min_px", "hflip": "hflip",
             "train_splits": "train_splits"}


def as_size(size) -> tuple[int, int]:
    """``64`` or ``(64, 96)`` or ``[64, 96]`` -> ``(H, W)`` positive ints."""
    import numbers

    if isinstance(size, numbers.Integral):
        size = (int(size), int(size))
    h, w = (int(s) for s in size)
    if h < 1 or w < 1:
        raise ValueError(f"input size must be positive, got {size!r}")
    return h, w
