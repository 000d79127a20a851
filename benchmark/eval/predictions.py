"""Predictions files: read, match to a dataset's test split, write, and score (``forscene-bench evaluate``).

Format, for methods written outside this framework: CSV (``.csv``) or Parquet (``.parquet`` / ``.pq``), one row
per *test* push of the dataset, columns ``push_id`` (the dataset's ids, ``pushes.parquet``) and ``pred_0`` ..
``pred_5`` (integer class indices 0-17, 17 = stop; labels after the first stop are ignored). Other columns are
ignored. Every test push must appear exactly once; ``runs/<run_id>/predictions/test_predictions.parquet``
(:func:`write_predictions`) has this format.

A dataset with outcome distributions (format 3: ``outcomes.parquet`` and the push table's event columns,
``benchmark.eval.outcomes``) is also scored against them (``expected_exact``, ``ceiling_exact``,
``normalised_exact``) and per subset (``scene_decided/exact``, ``event/fell/exact``, ...).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmark.data.format import LABEL_COLUMNS, labels_of, load_manifest, load_pushes
from benchmark.data.verify import verify_dataset
from benchmark.errors import PredictionsError
from benchmark.eval.metrics import evaluate
from benchmark.eval.outcomes import evaluation_inputs
from benchmark.eval.rules import score_floors
from benchmark.files.atomic import atomic_path
from benchmark.inputs.config import InputConfig, split_tables

PRED_COLUMNS = [f"pred_{t}" for t in range(6)]
SUMMARY_KEYS = ("exact", "exact_moving", "exact_ci_low", "exact_ci_high", "expected_exact", "ceiling_exact",
                "normalised_exact", "knear_1", "knear_2", "knear_3", "knear_4", "edit_1", "edit_2", "edit_3", "edit_4",
                "edit_5")  # the printed summary, in order; keys no metrics dict has are left out


def read_predictions(path):
    """A predictions file as a pandas DataFrame with push_id and pred_0..pred_5 (PredictionsError otherwise)."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise PredictionsError(f"{path}: predictions file not found")
    suffix = path.suffix.lower()
    try:
        if suffix == ".csv":
            df = pd.read_csv(path)
        elif suffix in (".parquet", ".pq"):
            df = pd.read_parquet(path)
        else:
            raise PredictionsError(f"{path}: unknown predictions format {suffix!r}; use .csv or .parquet")
    except PredictionsError:
        raise
    except Exception as e:
        raise PredictionsError(f"{path}: unreadable predictions file ({e})") from None
    missing = [c for c in ["push_id", *PRED_COLUMNS] if c not in df.columns]
    if missing:
        raise PredictionsError(f"{path}: missing columns {missing}; expected push_id, {', '.join(PRED_COLUMNS)}")
    dup = df["push_id"][df["push_id"].duplicated()]
    if len(dup):
        raise PredictionsError(f"{path}: {len(dup)} duplicated push ids, e.g. {list(dup.head(3))}")
    return df


def match_predictions(df, test_table, path) -> np.ndarray:
    """(N, 6) int64 predictions in the order of ``test_table``; PredictionsError on missing or extra ids."""
    ids = test_table["push_id"].astype(str)
    given = df["push_id"].astype(str)
    missing = ids[~ids.isin(set(given))]
    extra = given[~given.isin(set(ids))]
    problems = []
    if len(missing):
        problems.append(f"{len(missing)} test push ids missing, e.g. {list(missing.head(3))}")
    if len(extra):
        problems.append(f"{len(extra)} ids that are not test pushes of this dataset, e.g. {list(extra.head(3))}")
    if problems:
        raise PredictionsError(f"{path}: " + "; ".join(problems) + f" (the test split has {len(ids)} pushes)")
    arr = df.set_index(given)[PRED_COLUMNS].loc[ids.to_numpy()].to_numpy()
    if not np.issubdtype(arr.dtype, np.integer):
        if np.issubdtype(arr.dtype, np.floating) and np.isfinite(arr).all() and (arr == np.round(arr)).all():
            outside = (arr < 0) | (arr > 17)  # checked before the cast: 1e30 would wrap to a negative int64
            if outside.any():
                raise PredictionsError(f"{path}: columns pred_0..pred_5 must hold class indices 0..17, got "
                                       f"{arr[outside][0]:g}")
            arr = arr.astype(np.int64)
        else:
            raise PredictionsError(f"{path}: columns pred_0..pred_5 must hold integer class indices 0..17")
    return arr.astype(np.int64)


def write_predictions(path, test_table, preds: np.ndarray) -> Path:
    """The predictions file of a run: push_id, category, pred_0..5 and the true label_0..5, atomically."""
    import pandas as pd

    table = pd.DataFrame({"push_id": test_table["push_id"].to_numpy(), "category": test_table["category"].to_numpy()})
    for t, col in enumerate(PRED_COLUMNS):
        table[col] = preds[:, t].astype(np.int8)
    truth = labels_of(test_table)
    for t, col in enumerate(LABEL_COLUMNS):
        table[col] = truth[:, t].astype(np.int8)
    with atomic_path(path) as tmp:
        table.to_parquet(tmp, index=False)
    return Path(path)


def score_predictions(data_dir, path, verify: bool = True) -> dict[str, dict]:
    """Metrics of a predictions file on the dataset's test split, beside the floor rules fitted on the
    training split (when there is one): ``{"predictions": metrics, "most_frequent": metrics, ...}``; with the
    outcome metrics and the subsets' when the dataset has them (``benchmark.eval.outcomes.evaluation_inputs``).
    ``verify``: check the dataset's files against its checksum first (``benchmark.data.verify``)."""

    verify_dataset(data_dir) if verify else load_manifest(data_dir)
    tables = split_tables(load_pushes(data_dir), InputConfig(), str(data_dir), need=("test",))  # DatasetError: none
    train, test = tables["train"], tables["test"]
    preds = match_predictions(read_predictions(path), test, path)
    truth = labels_of(test)
    extra = evaluation_inputs(data_dir, test)  # outcomes and subsets, None where the dataset lacks them
    try:
        metrics = evaluate(truth, preds, test["category"].to_numpy(), **extra)
    except ValueError as e:
        raise PredictionsError(f"{path}: {e}") from None
    scores = {"predictions": metrics}
    if len(train):
        scores.update(score_floors(train, test, 0, Path(data_dir), **extra))
    return scores


SUBSET_ORDER = ("scene_decided", "free", "event/touched_wall", "event/touched_object", "event/fell",
                "event/toppled", "event/still")  # the evaluator's subsets (benchmark.eval.outcomes.push_subsets)


def subset_table(scores: dict[str, dict], key: str = "exact"):
    """``key`` (%) of each named metrics dict on every test push and on each subset the dicts carry (the
    scene-decided pushes, the free ones, each outcome event), with the subset's push count: a pandas DataFrame,
    one row per subset, rounded to 0.01. Empty when no dict has a subset (a dataset before format 3)."""
    import pandas as pd

    first = next(iter(scores.values()))
    subsets = [s for s in SUBSET_ORDER if f"{s}/n" in first]
    if not subsets:
        return pd.DataFrame()

    def percent(m: dict, name: str) -> float:  # a metric the evaluator left undefined (None) is NaN
        value = m.get(name)
        return float("nan") if value is None else 100.0 * value

    rows = {prefix.rstrip("/") or "all": {"n": int(first[f"{prefix}n"]), **{name: percent(m, f"{prefix}{key}")
                                                             for name, m in scores.items()}}
            for prefix in ["", *(f"{s}/" for s in subsets)]}
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index.name = f"test {key} (%) by subset"
    return out.round(2)


def summary_table(scores: dict[str, dict]):
    """The summary metrics (%) of each named metrics dict side by side, a pandas DataFrame (rounded to 0.01).

    Rows: the ``SUMMARY_KEYS`` at least one dict has (NaN for a dict without it: an older run or dataset)."""
    import pandas as pd

    first = next(iter(scores.values()))
    keys = [k for k in SUMMARY_KEYS if any(k in m for m in scores.values())]
    out = pd.DataFrame({name: [100.0 * m.get(k, float("nan")) for k in keys] for name, m in scores.items()},
                       index=pd.Index(keys, dtype=object))
    out.index.name = f"test (%), n={first.get('n', '?')}"
    return out.round(2)
