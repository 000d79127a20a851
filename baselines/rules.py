"""Rule baselines: the floors every learned model is printed beside ("training" = counting on the training split).

Each rule reads only columns of the push table that a model also sees (the force's azimuth and magnitude, the
query object's box), fits in milliseconds and predicts ``(N, 6)`` stop-padded label sequences:

* ``chance`` — the paper's chance row: for each push a length n drawn from the training distribution of moving
  steps (0..6), then n directions drawn uniformly from the 17, then stop; seeded by the run's seed.
* ``most_frequent`` — the most frequent training sequence (ties to the lexicographically smallest), for every
  push (``benchmark.eval.metrics.most_frequent_sequence``).
* ``force_direction`` — the force's azimuth class ``round(azimuth / 45) mod 8`` repeated n times, then stop,
  with one n in 0..6 per force level: the n that maximises exact accuracy on the training pushes of that level
  (ties to the smaller n). Levels the training split lacks use the n of all training pushes.
* ``force_lookup`` — the most frequent training sequence within each cell of (azimuth class x impulse bin),
  the impulse |J| binned at the training split's octiles; a cell with fewer than ``min_count`` training pushes
  falls back to ``force_direction``. The strongest floor that reads nothing but the force.
  ``decode=per_step`` (``--set model_kwargs.decode=per_step``) replaces each cell's most frequent *sequence*
  by its most frequent label *at each step* (ties to the smaller class), cut at the first stop: the paper's
  greedy decoder (``v_t = argmax o_t``, one step at a time) applied to the cell's exact per-step
  distributions. The gap between the two is what a per-step decoder loses on this task even when it knows the
  force perfectly (README, "Floors and ceilings").

A rule's fitted statistics are plain data (``state()``), saved with its run as JSON.
"""

from __future__ import annotations

import numpy as np

from benchmark.data.format import LABEL_COLUMNS, impulse_magnitude
from benchmark.eval.metrics import most_frequent_sequence
from benchmark.labels.directions import NUM_DIRECTIONS, SEQUENCE_LENGTH, STOP, terminate
from benchmark.registry import register_rule

N_AZIMUTH_CLASSES = 8  # the horizontal directions 0..7, 45 degrees apart


def _labels(table) -> np.ndarray:
    return terminate(table[LABEL_COLUMNS].to_numpy(np.int64))  # (N, 6)


def azimuth_class(azimuth_deg) -> np.ndarray:
    """The horizontal direction class nearest to the force's azimuth: ``round(azimuth / 45) mod 8``."""
    return np.mod(np.round(np.asarray(azimuth_deg, np.float64) / 45.0), N_AZIMUTH_CLASSES).astype(np.int64)


def repeat_direction(direction: np.ndarray, n: np.ndarray) -> np.ndarray:
    """(N,) direction classes and (N,) step counts 0..6 -> (N, 6) sequences: the direction n times, then stop."""
    steps = np.arange(SEQUENCE_LENGTH)[None, :]
    return np.where(steps < np.asarray(n)[:, None], np.asarray(direction)[:, None], STOP).astype(np.int64)




class Chance:
    """Random sequences: length from the training distribution, each step uniform over the 17 directions."""

    def __init__(self, seed: int = 0):
        self.seed = seed
        self.length_p: np.ndarray | None = None  # (7,) P(n moving steps = 0..6) on the training split

    def fit(self, train) -> Chance:
        moving = np.cumprod(_labels(train) != STOP, axis=1).sum(axis=1)  # (M,) moving steps before the stop
        self.length_p = np.bincount(moving, minlength=SEQUENCE_LENGTH + 1) / len(moving)
        return self

    def predict(self, table) -> np.ndarray:
        rng = np.random.default_rng(self.seed)
        n = rng.choice(SEQUENCE_LENGTH + 1, size=len(table), p=self.length_p)
        steps = rng.integers(0, NUM_DIRECTIONS, size=(len(table), SEQUENCE_LENGTH))
        return np.where(np.arange(SEQUENCE_LENGTH)[None, :] < n[:, None], steps, STOP).astype(np.int64)

    def state(self) -> dict:
        return {"seed": self.seed, "length_p": [float(p) for p in self.length_p]}


class MostFrequent:
    """The most frequent training sequence for every push."""

    def __init__(self, seed: int = 0):
        self.sequence: np.ndarray | None = None

    def fit(self, train) -> MostFrequent:
        self.sequence = most_frequent_sequence(_labels(train))
        return self

    def predict(self, table) -> np.ndarray:
        return np.tile(self.sequence, (len(table), 1))

    def state(self) -> dict:
        return {"sequence": [int(v) for v in self.sequence]}


def _best_n(direction: np.ndarray, labels: np.ndarray) -> int:
    """The n in 0..6 whose 'direction n times, then stop' is exactly right most often (ties: smaller n)."""
    hits = [int((repeat_direction(direction, np.full(len(direction), n)) == labels).all(axis=1).sum())
            for n in range(SEQUENCE_LENGTH + 1)]
    return int(np.argmax(hits))


class ForceDirection:
    """The force's azimuth class n times, then stop; n per force level, chosen on the training pushes."""

    def __init__(self, seed: int = 0):
        self.n_by_level: dict[int, int] = {}
        self.n_all = 0

    def fit(self, train) -> ForceDirection:
        labels, direction = _labels(train), azimuth_class(train["azimuth_deg"])
        levels = train["level"].to_numpy(np.int64)
        self.n_all = _best_n(direction, labels)
        self.n_by_level = {int(lv): _best_n(direction[levels == lv], labels[levels == lv]) for lv in np.unique(levels)}
        return self

    def predict(self, table) -> np.ndarray:
        n = np.array([self.n_by_level.get(int(lv), self.n_all) for lv in table["level"].to_numpy(np.int64)])
        return repeat_direction(azimuth_class(table["azimuth_deg"]), n.astype(np.int64))

    def state(self) -> dict:
        return {"n_by_level": {str(k): v for k, v in self.n_by_level.items()}, "n_all": self.n_all}


def per_step_mode(labels: np.ndarray) -> np.ndarray:
    """(M, 6) terminated sequences -> (6,): the most frequent label at each step (ties to the smaller class),
    cut at the first stop (a greedy per-step decoder on the empirical per-step distributions)."""
    modes = [np.bincount(labels[:, t], minlength=STOP + 1).argmax() for t in range(labels.shape[1])]
    return terminate(np.asarray(modes, np.int64)[None, :])[0]


class ForceLookup:
    """Most frequent training sequence per (azimuth class, |J| octile) cell; sparse cells use ForceDirection."""

    def __init__(self, seed: int = 0, bins: int = 8, min_count: int = 5, decode: str = "joint"):
        if decode not in ("joint", "per_step"):
            raise ValueError(f"decode must be 'joint' or 'per_step', got {decode!r}")
        self.bins, self.min_count, self.decode = bins, min_count, decode
        self.edges: np.ndarray | None = None  # (bins - 1,) inner |J| bin edges, N s
        self.table: dict[tuple[int, int], np.ndarray] = {}
        self.fallback = ForceDirection(seed)

    def _cells(self, table) -> tuple[np.ndarray, np.ndarray]:
        return azimuth_class(table["azimuth_deg"]), np.searchsorted(self.edges, impulse_magnitude(table), side="right")

    def fit(self, train) -> ForceLookup:
        self.fallback.fit(train)
        self.edges = np.quantile(impulse_magnitude(train), np.arange(1, self.bins) / self.bins)
        labels = _labels(train)
        az, jb = self._cells(train)
        self.table = {}
        for a in range(N_AZIMUTH_CLASSES):
            for b in range(self.bins):
                sel = (az == a) & (jb == b)
                if sel.sum() >= self.min_count:
                    self.table[(a, b)] = (most_frequent_sequence(labels[sel]) if self.decode == "joint"
                                          else per_step_mode(labels[sel]))
        return self

    def predict(self, table) -> np.ndarray:
        out = self.fallback.predict(table)
        az, jb = self._cells(table)
        for i, key in enumerate(zip(az.tolist(), jb.tolist())):
            if key in self.table:
                out[i] = self.table[key]
        return out

    def state(self) -> dict:
        return {"bins": self.bins, "min_count": self.min_count, "decode": self.decode, "edges": [float(e) for e in self.edges],
                "cells": {f"{a},{b}": [int(v) for v in seq] for (a, b), seq in self.table.items()},
                "fallback": self.fallback.state()}


register_rule("chance", Chance, "chance: random sequences, length from the training distribution (paper's chance row)",
              reads="training labels")
register_rule("most_frequent", MostFrequent, "floor: the most frequent training sequence for every push",
              reads="training labels")
register_rule("force_direction", ForceDirection,
              "floor: the force's azimuth class n times then stop, n per force level fitted on training pushes",
              reads="force azimuth, level")
register_rule("force_lookup", ForceLookup,
              "floor: most frequent training sequence per (force azimuth class, impulse octile) cell",
              reads="force azimuth, impulse")
