"""The loaders' batch sampler: which rows form each batch, epoch by epoch, with a position a resumed run continues
from (``ForSceneDataModule`` and the depth estimator's data module both use it)."""

from __future__ import annotations

import math

import numpy as np
import torch


class EpochBatches(torch.utils.data.Sampler):
    """The batches of one split, epoch by epoch: a batch sampler with a resumable position.

    Training (``shuffle=True``): epoch e's order is ``default_rng([seed, e]).permutation(n)``, cut into
    ``batch_size`` batches (the last, partial one dropped when there is more than one batch); with ``mirror``
    each row also gets a coin flip from the same generator, and batches are (row, mirror) pairs. Evaluation
    (``shuffle=False``): the rows in order, the last batch partial. With ``world_size`` > 1 process ``rank``
    takes training batches ``rank, rank + world_size, ...`` (each process the same count) and evaluation rows
    ``rank, rank + world_size, ...`` padded with the shard's last row to ``ceil(n / world_size)``.

    Lightning calls :meth:`set_epoch` at each epoch start; :meth:`resume` makes the next pass over ``epoch``
    skip its first ``done`` batches.
    """

    def __init__(self, n: int, batch_size: int, *, shuffle: bool, seed: int = 0, mirror: bool = False,
                 rank: int = 0, world_size: int = 1):
        self.n, self.batch_size, self.shuffle, self.seed, self.mirror = n, batch_size, shuffle, seed, mirror
        self.rank, self.world_size = rank, world_size
        self.epoch = 0
        self._skip: tuple[int, int] | None = None  # (epoch, batches to skip) after a resume

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume(self, epoch: int, done: int) -> None:
        self.epoch = int(epoch)
        self._skip = (int(epoch), int(done))

    def _plan(self) -> list[np.ndarray]:
        """This process's batches of the current epoch: (B,) rows, or (B, 2) (row, mirror) pairs."""
        if not self.shuffle:
            rows = np.arange(self.n)[self.rank::self.world_size]
            per = math.ceil(self.n / self.world_size)
            if len(rows) < per:
                rows = np.concatenate([rows, np.full(per - len(rows), rows[-1] if len(rows) else 0)])
            return [rows[i:i + self.batch_size] for i in range(0, len(rows), self.batch_size)]
        rng = np.random.default_rng([self.seed, self.epoch])
        order = rng.permutation(self.n)  # (n,)
        items = np.stack([order, rng.random(self.n) < 0.5], axis=1).astype(np.int64) if self.mirror else order
        count = self.n // self.batch_size if self.n > self.batch_size else 1  # the last partial batch dropped
        batches = [items[i * self.batch_size:(i + 1) * self.batch_size] for i in range(count)]
        return batches[self.rank::self.world_size][: max(1, count // self.world_size)]

    def __len__(self) -> int:
        return len(self._plan())

    def __iter__(self):
        skip = 0
        if self._skip is not None and self._skip[0] == self.epoch:
            skip = self._skip[1]
        self._skip = None
        for batch in self._plan()[skip:]:
            yield batch.tolist() if batch.ndim == 1 else batch
