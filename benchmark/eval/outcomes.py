"""Outcome distributions and push subsets: what the evaluator needs beyond the labels (dataset format 3).

For every val and test push, format 3 stores the push re-simulated K times under a small geometric
perturbation of the scene, as a long table ``outcomes.parquet`` at the dataset root: columns ``push_id``,
``label_0`` .. ``label_5`` (class indices 0..17, 17 = stop, padded with stop) and ``count`` (how many of the K
re-simulations gave that sequence; the counts of a push sum to K). Train pushes have no rows. The push table
gains the per-push columns ``n_outcomes``, ``moved``, ``touched_wall``, ``touched_object``, ``fell``,
``toppled`` and ``scene_decided`` (the label differs from the free-space label: the same push with the object
alone on an infinite support plane).

* :func:`load_outcomes` reads the long table (None for a dataset without one: an older format).
* :func:`outcomes_of` aligns it to the rows of a push table, as :class:`Outcomes` (the evaluator's input).
* :func:`push_subsets` gives the boolean masks of the subsets reported separately (only for present columns).
* :func:`evaluation_inputs` gives both for a dataset folder and its test table, as ``evaluate`` keywords.

Conventions: sequences are *terminated* (``directions.terminate``: labels after the first stop become stop),
and entries of one push whose terminated sequences coincide are merged (their shares summed).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmark.data.format import load_outcome_table
from benchmark.errors import DatasetError
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH, terminate

OUTCOMES_FILE = "outcomes.parquet"  # at the dataset root
OUTCOME_LABEL_COLUMNS = [f"label_{t}" for t in range(SEQUENCE_LENGTH)]  # as the push table's label columns
EVENTS = ("touched_wall", "touched_object", "fell", "toppled")  # push-table columns, subsets "event/<name>"
_CODE_BASE = np.int64(NUM_CLASSES) ** np.arange(SEQUENCE_LENGTH - 1, -1, -1, dtype=np.int64)  # (6,) 18^5 .. 1
_CODES_PER_ROW = int(NUM_CLASSES) ** SEQUENCE_LENGTH  # 18^6 distinct sequences: a row's key span


@dataclass
class Outcomes:
    """Outcome distributions of some of N evaluated pushes, as M entries (one per push and sequence).

    ``row`` ``(M,)`` int64: the push's index in 0..N-1 (pushes without a distribution have no entries);
    ``sequences`` ``(M, 6)`` int64: class indices 0..17, 17 = stop; ``share`` ``(M,)`` float64: the fraction
    of the push's re-simulations that gave the sequence (the shares of one row sum to 1)."""

    row: np.ndarray
    sequences: np.ndarray
    share: np.ndarray

    def select(self, mask: np.ndarray) -> Outcomes:
        """The entries of the pushes where ``mask`` ``(N,)`` bool is True, rows renumbered to 0..mask.sum()-1."""
        mask = np.asarray(mask, dtype=bool)
        new_row = np.cumsum(mask) - 1  # (N,) a kept push's index among the kept pushes
        keep = mask[self.row]  # (M,)
        return Outcomes(new_row[self.row[keep]].astype(np.int64), self.sequences[keep], self.share[keep])

    def __len__(self) -> int:
        return int(np.asarray(self.row).shape[0])


def sequence_codes(sequences) -> np.ndarray:
    """``(M, 6)`` terminated label sequences -> ``(M,)`` int64 codes (base 18), equal iff the sequences are."""
    return np.asarray(sequences, dtype=np.int64) @ _CODE_BASE


def merge_entries(row: np.ndarray, sequences: np.ndarray, weight: np.ndarray) -> Outcomes:
    """Entries terminated and merged per (row, sequence), weights summed, sorted by row then sequence.

    ``weight`` is a count or a share; the result's ``share`` holds the summed weights as given (not
    normalised)."""
    sequences = terminate(np.asarray(sequences, dtype=np.int64).reshape(-1, SEQUENCE_LENGTH))
    row = np.asarray(row, dtype=np.int64)
    keys = row * _CODES_PER_ROW + sequence_codes(sequences)  # (M,) unique per (row, sequence); int64 for N < 10^10
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    summed = np.bincount(inverse.ravel(), weights=np.asarray(weight, dtype=np.float64), minlength=len(unique))
    return Outcomes(row[first], sequences[first], summed)


def load_outcomes(data_dir: str | os.PathLike):
    """The outcome table ``outcomes.parquet`` of a dataset folder as a pandas DataFrame
    (``benchmark.data.format.load_outcome_table``), or None if it has none (an older format)."""

    if not (Path(data_dir) / OUTCOMES_FILE).is_file():
        return None
    return load_outcome_table(data_dir)


def outcomes_of(test_table, outcome_table) -> Outcomes | None:
    """The outcome distributions of the pushes of ``test_table``, rows in its order (matched by ``push_id``).

    ``outcome_table``: the long table (``push_id``, ``label_0`` .. ``label_5``, ``count``); rows of other
    pushes are ignored, pushes without rows (or with counts summing to 0) get no entries. Shares = count /
    the push's total count. None if ``outcome_table`` is None or has no rows. ValueError on missing columns,
    a label outside 0..17, a negative count or duplicated push ids in ``test_table``."""
    if outcome_table is None or len(outcome_table) == 0:
        return None
    missing = [c for c in ["push_id", *OUTCOME_LABEL_COLUMNS, "count"] if c not in outcome_table.columns]
    if missing:
        raise ValueError(f"outcome_table lacks column(s) {', '.join(missing)}")
    import pandas as pd

    ids = pd.Index(test_table["push_id"].astype(str).to_numpy())
    if not ids.is_unique:
        raise ValueError(f"test_table has {int(ids.duplicated().sum())} duplicated push ids; push_id must be unique")
    row = ids.get_indexer(outcome_table["push_id"].astype(str).to_numpy())  # (M,) -1: not a push of test_table
    counts = outcome_table["count"].to_numpy(dtype=np.float64)
    if (counts < 0).any() or not np.isfinite(counts).all():
        bad = int(np.flatnonzero((counts < 0) | ~np.isfinite(counts))[0])
        raise ValueError(f"outcome_table has count {counts[bad]} for push {outcome_table['push_id'].iloc[bad]!r}; "
                         "counts must be >= 0")
    labels = outcome_table[OUTCOME_LABEL_COLUMNS].to_numpy(np.int64)  # (M, 6)
    bad = (labels < 0) | (labels >= NUM_CLASSES)
    if bad.any():
        at, col = (int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"outcome_table has label {labels[at, col]} in column label_{col} for push "
                         f"{outcome_table['push_id'].iloc[at]!r}; labels must be in 0..{NUM_CLASSES - 1}")
    keep = (row >= 0) & (counts > 0)
    merged = merge_entries(row[keep], labels[keep], counts[keep])
    totals = np.bincount(merged.row, weights=merged.share, minlength=len(ids))  # (N,) K per push with entries
    merged.share = merged.share / totals[merged.row]
    return merged


def push_subsets(test_table) -> dict[str, np.ndarray]:
    """Boolean ``(N,)`` masks of the subsets reported separately, for the columns ``test_table`` has.

    ``scene_decided`` (the label differs from the free-space label) and ``free`` (its complement); per event
    ``event/touched_wall``, ``event/touched_object``, ``event/fell``, ``event/toppled``, and ``event/still``
    (not ``moved``). A push whose value is missing (NA) is in neither a subset nor its complement."""

    def column(name: str) -> tuple[np.ndarray, np.ndarray]:  # (values, known) (N,) bool each
        known = test_table[name].notna().to_numpy()
        return test_table[name].to_numpy(dtype=bool, na_value=False), known

    out: dict[str, np.ndarray] = {}
    if "scene_decided" in test_table.columns:
        decided, known = column("scene_decided")
        out["scene_decided"], out["free"] = decided & known, ~decided & known
    for event in EVENTS:
        if event in test_table.columns:
            out[f"event/{event}"] = column(event)[0]
    if "moved" in test_table.columns:
        moved, known = column("moved")
        out["event/still"] = ~moved & known
    return out


def evaluation_inputs(data_dir: str | os.PathLike, test_table) -> dict:
    """``evaluate`` keywords for the pushes of ``test_table`` of the dataset ``data_dir``: ``outcomes`` (None
    without ``outcomes.parquet``) and ``subsets`` (None without the push-table columns). DatasetError names
    an outcome table that cannot be used."""

    try:
        outcomes = outcomes_of(test_table, load_outcomes(data_dir))
    except DatasetError:
        raise
    except ValueError as e:
        raise DatasetError(f"{Path(data_dir) / OUTCOMES_FILE}: {e}") from None
    return {"outcomes": outcomes, "subsets": push_subsets(test_table) or None}
