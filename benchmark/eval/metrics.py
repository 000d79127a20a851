"""The evaluator: label arrays in, a flat dict of named metrics out (docs/conventions.md, "Metrics").

A tiny contract in the manner of OGB's ``Evaluator(name).eval(...)`` and ``phyre.Evaluator``: it never needs
a model, only two integer arrays of shape ``(N, 6)`` holding class indices 0-17 (17 = stop), as stored by the
dataset (``benchmark.labels.directions``). Inputs are checked strictly (see ``EXPECTED_INPUT_FORMAT``).

Every sequence is first *terminated*: everything after its first stop becomes stop, so labels after the first
stop never count (``directions.terminate``). The conventions of each metric:

``exact``
    The predicted and true sequences are equal up to and including the first stop (equivalently: all 6
    terminated labels equal). Share over all ``n`` test sequences.
``exact_moving``
    The same, over the ``n_moving`` sequences whose truth is not all stop -- the number the authors' released
    code reports (it leaves out samples whose truth is all stop). NaN if there are none.
``exact_ci_low``, ``exact_ci_high``
    The exact binomial (Clopper-Pearson) 95 % interval of ``exact``: the number of exactly right sequences is
    Binomial(n, p), and the interval is ``scipy.stats.binomtest(k, n).proportion_ci(0.95, "exact")``. It never
    has zero width (at k = n it is [(alpha / 2) ** (1 / n), 1]) and covers p at least 95 % of the time.
``knear_{k}``, k = 0..4
    A step is right if the predicted class is among the k nearest directions to the true one by angle
    (k = 0: the same class). Ties in angle go to the lower class index, so the set for k always has k + 1
    members. Stop matches only stop. A sequence is right if it has the same length and every step is right;
    on terminated arrays this is "all 6 steps right", because a length mismatch puts a stop against a
    direction at some step. ``knear_0 == exact``.
``edit_{k}``, k = 0..5
    Levenshtein distance (unit insert, delete, substitute) between the two sequences of direction classes
    with the terminal stop removed (no motion = the empty sequence, so it has length 0..6); the share of
    sequences within distance k. ``edit_0 == exact``.
``exact_len{L}``, ``n_len{L}``, L = 1..6
    ``exact`` and the count among sequences whose *true* length is L, the paper's length: labels up to and
    including the first stop, no motion = 1, at most 6 (``directions.sequence_length``; a sequence of 5
    moves and a stop and one of 6 moves both have length 6). NaN where the count is 0.
``exact_cat/{name}``, ``n_cat/{name}``
    ``exact`` and the count per object category, when ``categories`` (N strings) is given.
``expected_exact``, ``ceiling_exact``, ``normalised_exact``, ``n_outcomes``
    With ``outcomes`` (dataset format 3's outcome distributions, :mod:`benchmark.eval.outcomes`): a push with
    a distribution was simulated K more times under a small geometric perturbation of its scene, and sequence
    s came out a share q(s) of the times. ``expected_exact`` is the mean, over the ``n_outcomes`` pushes with
    a distribution, of q(predicted sequence): the exact accuracy expected against a truth drawn from the
    distribution (a prediction not among the outcomes scores 0). ``ceiling_exact`` is the mean of max_s q(s):
    what the best possible predictor (the most likely outcome of every push) scores under that noise, and
    ``normalised_exact`` = expected_exact / ceiling_exact (1 = as good as the noise allows). Sequences are
    compared terminated; pushes without a distribution are left out of all four. NaN when ``n_outcomes`` is 0.
    Example, K = 4: push A came out (3, stop) 3 times and (4, stop) once, push B (stop) twice and (5, 5, stop)
    twice. Predicting (3, stop) for A and (7, stop) for B gives expected_exact = (3/4 + 0) / 2 = 0.375,
    ceiling_exact = (3/4 + 2/4) / 2 = 0.625, normalised_exact = 0.375 / 0.625 = 0.6 and n_outcomes = 2.
``{subset}/{metric}``
    With ``subsets`` (name -> ``(N,)`` bool mask; :func:`benchmark.eval.outcomes.push_subsets` gives
    ``scene_decided``, ``free`` and ``event/...``): every metric above, the outcome ones included, on the
    subset's pushes alone (no per-category and no nested subset keys). An empty subset gives ``{subset}/n``
    = 0 alone. Names may hold letters, digits, ``_ - . /`` and spaces only (MLflow's metric-name characters).
``n``, ``n_moving``, ``n_outcomes``
    Counts (int). Every other value is a float fraction in [0, 1] or NaN.
"""

from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

from benchmark.eval.outcomes import Outcomes, merge_entries, sequence_codes
from benchmark.labels.directions import (
    DIRECTIONS,
    NUM_CLASSES,
    NUM_DIRECTIONS,
    SEQUENCE_LENGTH,
    STOP,
    sequence_length,
    terminate,
)

KNEAR_KS = (0, 1, 2, 3, 4)  # k of the k-nearest relaxation (paper fig. 5a)
EDIT_KS = (0, 1, 2, 3, 4, 5)  # k of the edit-distance relaxation (paper fig. 5b)
LENGTHS = tuple(range(1, SEQUENCE_LENGTH + 1))  # the paper's sequence lengths 1..6
CONFIDENCE = 0.95  # coverage of the exact interval
_NEVER = NUM_CLASSES  # the k-nearest rank of a pair that never matches (stop vs a direction)
_ANGLE_DECIMALS = 6  # angles (degrees) are rounded so float noise cannot break a tie in angle
OUTCOME_METRICS = ("expected_exact", "ceiling_exact", "normalised_exact", "n_outcomes")  # keys with outcomes
SHARE_TOLERANCE = 1e-6  # the shares of one push must sum to 1 within this
SUBSET_NAME = re.compile(r"[A-Za-z0-9_\-. /]+")  # the characters MLflow allows in a metric name

EXPECTED_INPUT_FORMAT = f"""\
Evaluator.eval(y_true, y_pred, categories=None, *, outcomes=None, subsets=None)
  y_true:     numpy array or torch tensor, shape (N, {SEQUENCE_LENGTH}), integer dtype, values 0..{NUM_CLASSES - 1};
              the true label sequences: 0..{NUM_DIRECTIONS - 1} are directions, {STOP} is stop; padded with stop.
  y_pred:     the same shape and contract: the predicted label sequences.
  categories: optional, N strings (object category per row) for the per-category numbers.
  outcomes:   optional, benchmark.eval.outcomes.Outcomes: M entries (push, sequence, share) of the outcome
              distributions of some of the N pushes: row (M,) integer in 0..N-1, sequences
              (M, {SEQUENCE_LENGTH}) integer in 0..{NUM_CLASSES - 1}, share (M,) float >= 0; the shares of each row
              sum to 1 (within {SHARE_TOLERANCE:g}).
  subsets:    optional, dict: name (letters, digits, _ - . / and spaces) -> (N,) bool mask of the pushes in it.
Labels after a row's first stop are ignored. N >= 1. Anything else raises ValueError naming the argument,
the offending shape or dtype, and for a bad value the value and its row index."""

EXPECTED_OUTPUT_FORMAT = """\
A flat dict: 'n', 'n_moving' (int); 'exact', 'exact_moving', 'exact_ci_low', 'exact_ci_high',
'knear_0'..'knear_4', 'edit_0'..'edit_5', 'exact_len1'..'exact_len6' (float in [0, 1], NaN where empty);
'n_len1'..'n_len6' (int); with outcomes also 'expected_exact', 'ceiling_exact', 'normalised_exact' (float,
NaN without a distribution) and 'n_outcomes' (int); with categories also 'exact_cat/{name}' (float) and
'n_cat/{name}' (int); with subsets also '{subset}/{key}' for every key above but the per-category ones
(only '{subset}/n' = 0 for an empty subset)."""


# --------------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------------


def _to_numpy(x) -> np.ndarray:
    """A numpy view of ``x``; torch tensors are detected by duck typing, so torch is never imported here."""
    if hasattr(x, "detach") and hasattr(x, "cpu"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def check_labels(x, name: str) -> np.ndarray:
    """``x`` as an int64 ``(N, 6)`` array, or ValueError naming ``name`` and what is wrong."""
    arr = _to_numpy(x)
    if arr.ndim != 2 or arr.shape[1] != SEQUENCE_LENGTH:
        raise ValueError(f"{name} must be 2-D with shape (N, {SEQUENCE_LENGTH}), got shape {tuple(arr.shape)}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} has no rows (shape {tuple(arr.shape)}); need at least one sequence")
    if not np.issubdtype(arr.dtype, np.integer):  # bool and float are not integer dtypes
        raise ValueError(
            f"{name} must have an integer dtype (class indices 0..{NUM_CLASSES - 1}), got dtype {arr.dtype}"
        )
    bad = (arr < 0) | (arr >= NUM_CLASSES)  # (N, 6)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])  # first bad value in row-major order
        raise ValueError(
            f"{name} has label {arr[row, col]} at row {row} (column {col}); "
            f"labels must be in 0..{NUM_CLASSES - 1} ({STOP} = stop)"
        )
    return arr.astype(np.int64, copy=False)


def _check_pair(y_true, y_pred) -> tuple[np.ndarray, np.ndarray]:
    """Both label arrays checked, of the same shape, and terminated at their first stop."""
    truth = check_labels(y_true, "y_true")
    pred = check_labels(y_pred, "y_pred")
    if truth.shape != pred.shape:
        raise ValueError(
            f"y_true and y_pred must have the same shape, got {tuple(truth.shape)} and {tuple(pred.shape)}"
        )
    return terminate(truth), terminate(pred)


def _check_categories(categories, n: int) -> np.ndarray:
    """``categories`` as a 1-D array of ``n`` strings, or ValueError."""
    cats = _to_numpy(categories)
    if cats.ndim != 1 or cats.shape[0] != n:
        raise ValueError(f"categories must be 1-D with one entry per row ({n},), got shape {tuple(cats.shape)}")
    return cats.astype(str)


def _check_outcomes(outcomes, n: int) -> Outcomes:
    """``outcomes`` checked against ``n`` pushes, terminated and merged per (row, sequence); or ValueError."""
    if not all(hasattr(outcomes, a) for a in ("row", "sequences", "share")):
        raise ValueError(f"outcomes must be an Outcomes (row, sequences, share), got {type(outcomes).__name__}")
    row, sequences, share = (_to_numpy(x) for x in (outcomes.row, outcomes.sequences, outcomes.share))
    if row.ndim != 1 or not np.issubdtype(row.dtype, np.integer):
        raise ValueError(f"outcomes.row must be 1-D with an integer dtype, got shape {tuple(row.shape)} and "
                         f"dtype {row.dtype}")
    m = row.shape[0]
    if sequences.shape != (m, SEQUENCE_LENGTH):
        raise ValueError(f"outcomes.sequences must have shape (M, {SEQUENCE_LENGTH}) with M = {m} (the length of "
                         f"outcomes.row), got shape {tuple(sequences.shape)}")
    if share.shape != (m,) or not (np.issubdtype(share.dtype, np.floating) or np.issubdtype(share.dtype, np.integer)):
        raise ValueError(f"outcomes.share must be 1-D numbers of shape ({m},) (the length of outcomes.row), got "
                         f"shape {tuple(share.shape)} and dtype {share.dtype}")
    bad = (row < 0) | (row >= n)
    if bad.any():
        at = int(np.flatnonzero(bad)[0])
        raise ValueError(f"outcomes.row has index {row[at]} at entry {at}; indices must be in 0..{n - 1} "
                         f"(the {n} evaluated pushes)")
    if m:
        sequences = check_labels(sequences, "outcomes.sequences")
    row, share = row.astype(np.int64), share.astype(np.float64)
    bad = ~np.isfinite(share) | (share < 0)
    if bad.any():
        at = int(np.flatnonzero(bad)[0])
        raise ValueError(f"outcomes.share has share {share[at]} at entry {at} (row {row[at]}); shares must be >= 0")
    totals = np.bincount(row, weights=share, minlength=n)  # (N,)
    bad = (np.bincount(row, minlength=n) > 0) & (np.abs(totals - 1.0) > SHARE_TOLERANCE)
    if bad.any():
        at = int(np.flatnonzero(bad)[0])
        raise ValueError(f"outcomes.share of row {at} sums to {float(totals[at])!r}; the shares of a push must sum "
                         f"to 1 (within {SHARE_TOLERANCE:g})")
    return merge_entries(row, sequences, share)


def _check_subsets(subsets, n: int) -> dict[str, np.ndarray]:
    """``subsets`` as a dict of ``(n,)`` bool arrays with valid names, or ValueError."""
    if not isinstance(subsets, dict):
        raise ValueError(f"subsets must be a dict of name -> (N,) bool mask, got {type(subsets).__name__}")
    out = {}
    for name, mask in subsets.items():
        if not isinstance(name, str) or not SUBSET_NAME.fullmatch(name):
            raise ValueError(f"subsets has name {name!r}; names may hold letters, digits, '_', '-', '.', '/' "
                             "and spaces only")
        arr = _to_numpy(mask)
        if arr.shape != (n,):
            raise ValueError(f"subsets[{name!r}] must be 1-D with one entry per row ({n},), got shape "
                             f"{tuple(arr.shape)}")
        if arr.dtype != np.bool_:
            raise ValueError(f"subsets[{name!r}] must have dtype bool, got dtype {arr.dtype}")
        out[name] = arr
    return out


# --------------------------------------------------------------------------------------------------------
# k-nearest directions
# --------------------------------------------------------------------------------------------------------


def direction_angles() -> np.ndarray:
    """``(17, 17)`` angles in degrees between the direction vectors, rounded to ``_ANGLE_DECIMALS``."""
    cosine = np.clip(DIRECTIONS @ DIRECTIONS.T, -1.0, 1.0)
    return np.round(np.degrees(np.arccos(cosine)), _ANGLE_DECIMALS)


@lru_cache(maxsize=1)
def knear_rank_table() -> np.ndarray:
    """``(18, 18)`` int table: ``rank[t, p]`` is p's place among the directions nearest to t (t itself is 0).

    Order: by angle, ties to the lower class index. Stop has rank 0 against stop and ``_NEVER`` (18) against
    any direction, and a direction has rank ``_NEVER`` against stop. So ``rank <= k`` is the k-nearest test.
    """
    angles = direction_angles()  # (17, 17)
    rank = np.full((NUM_CLASSES, NUM_CLASSES), _NEVER, dtype=np.int64)
    index = np.arange(NUM_DIRECTIONS)
    for t in range(NUM_DIRECTIONS):
        order = np.lexsort((index, angles[t]))  # primary key angle, secondary key class index
        rank[t, order] = index
    rank[STOP, STOP] = 0
    rank.setflags(write=False)
    return rank


def knear_table(k: int) -> np.ndarray:
    """``(18, 18)`` bool table: ``table[t, p]`` is True if p is among the k nearest classes to t (k + 1 each)."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < NUM_DIRECTIONS:
        raise ValueError(f"k must be an integer in 0..{NUM_DIRECTIONS - 1}, got {k!r}")
    return knear_rank_table() <= k


# --------------------------------------------------------------------------------------------------------
# Edit distance
# --------------------------------------------------------------------------------------------------------


def edit_distance(a, b) -> np.ndarray:
    """Levenshtein distance between label sequences with the terminal stop removed, batched.

    ``a``, ``b``: ``(N, T)`` (or one ``(T,)`` sequence each) of class indices; everything from the first stop
    on is dropped, so a sequence that does not move is empty. Returns ``(N,)`` int64 (or a scalar for 1-D).
    The dynamic programme fills its table one row (all N sequences at once) per step of ``a``.
    """
    a, b = np.asarray(a, dtype=np.int64), np.asarray(b, dtype=np.int64)
    single = a.ndim == 1
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    if a.shape[0] != b.shape[0] or a.ndim != 2 or b.ndim != 2:
        raise ValueError(f"edit_distance needs (N, T) arrays with the same N, got {a.shape} and {b.shape}")
    a, b = terminate(a), terminate(b)
    len_a, len_b = (a != STOP).sum(axis=1), (b != STOP).sum(axis=1)  # (N,) moves each; terminated arrays
    n, tb = a.shape[0], b.shape[1]
    a_steps, b_steps = np.ascontiguousarray(a.T), np.ascontiguousarray(b.T)  # (Ta, N), (Tb, N)
    cols = np.arange(n)

    # One row of the table at a time: row[j, r] = distance between a[r, :i] and b[r, :j], shape (Tb+1, N),
    # int16 (distances are at most Ta + Tb) because small integers make numpy's elementwise work fast.
    # Cells beyond a sequence's own lengths compare padded stops, but the one read, (len_a, len_b), does not.
    row = np.repeat(np.arange(tb + 1, dtype=np.int16)[:, None], n, axis=1)  # i = 0: j insertions
    dist = row[len_b, cols]  # (N,) right for the sequences with len_a == 0
    for i in range(1, a.shape[1] + 1):
        mismatch = (a_steps[i - 1] != b_steps).astype(np.int16)  # (Tb, N)
        new = np.empty_like(row)
        new[0] = i  # i deletions
        new[1:] = np.minimum(row[1:] + 1, row[:-1] + mismatch)  # deletion, or substitution / match
        for j in range(1, tb + 1):  # insertion: from the left neighbour in the same row
            np.minimum(new[j], new[j - 1] + 1, out=new[j])
        row = new
        dist = np.where(len_a == i, row[len_b, cols], dist)
    dist = dist.astype(np.int64)
    return dist[0] if single else dist


# --------------------------------------------------------------------------------------------------------
# Aggregation helpers
# --------------------------------------------------------------------------------------------------------


def _share(correct: np.ndarray) -> float:
    """Mean of a bool vector as a float; NaN when it is empty."""
    return float(correct.mean()) if correct.size else float("nan")


def binomial_interval(correct, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Exact binomial (Clopper-Pearson) interval of the share of True in ``correct`` ``(N,)``; NaN if empty."""
    from scipy.stats import binomtest

    correct = np.asarray(correct, dtype=bool)
    if correct.size == 0:
        return float("nan"), float("nan")
    ci = binomtest(int(correct.sum()), int(correct.size)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def _grouped_exact(exact: np.ndarray, groups: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-group counts and exact shares: ``groups`` ``(N,)`` ints in 0..n_groups-1 -> two ``(n_groups,)``."""
    counts = np.bincount(groups, minlength=n_groups)
    hits = np.bincount(groups, weights=exact, minlength=n_groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        shares = np.where(counts > 0, hits / np.maximum(counts, 1), np.nan)
    return counts, shares


def _outcome_metrics(pred: np.ndarray, outcomes: Outcomes, n: int) -> dict[str, float]:
    """The outcome metrics of terminated predictions ``(n, 6)`` under checked, merged ``outcomes``."""
    row, share = outcomes.row, outcomes.share
    hit = sequence_codes(outcomes.sequences) == sequence_codes(pred)[row]  # (M,) the entry is the prediction
    expected = np.bincount(row, weights=share * hit, minlength=n)  # (n,) share of the predicted sequence
    ceiling = np.zeros(n)
    np.maximum.at(ceiling, row, share)  # (n,) share of the most likely outcome
    has = np.bincount(row, minlength=n) > 0  # (n,) the push has a distribution
    if not has.any():
        nan = float("nan")
        return {"expected_exact": nan, "ceiling_exact": nan, "normalised_exact": nan, "n_outcomes": 0}
    expected_exact, ceiling_exact = float(expected[has].mean()), float(ceiling[has].mean())
    return {"expected_exact": expected_exact, "ceiling_exact": ceiling_exact,
            "normalised_exact": expected_exact / ceiling_exact, "n_outcomes": int(has.sum())}


# --------------------------------------------------------------------------------------------------------
# The evaluator
# --------------------------------------------------------------------------------------------------------


def evaluate(y_true, y_pred, categories=None, *, outcomes: Outcomes | None = None,
             subsets: dict[str, np.ndarray] | None = None, confidence: float = CONFIDENCE, n_boot=None,
             seed=None) -> dict[str, float]:
    """All metrics of the module docstring for label arrays ``(N, 6)``; a flat dict in a fixed key order:
    the label metrics, the outcome metrics (with ``outcomes``), the per-category numbers (with ``categories``),
    then each subset's metrics (with ``subsets``, in their order).

    ``outcomes``: the outcome distributions of (some of) the N pushes; ``subsets``: name -> ``(N,)`` bool
    mask. ``confidence``: of the exact interval. ``n_boot`` and ``seed`` (of the bootstrap interval this
    evaluator used before) are accepted for old callers and have no effect: the exact interval needs no
    resampling."""
    truth, pred = _check_pair(y_true, y_pred)  # (N, 6) each, terminated
    n = truth.shape[0]
    cats = None if categories is None else _check_categories(categories, n)
    checked = None if outcomes is None else _check_outcomes(outcomes, n)
    masks = None if subsets is None else _check_subsets(subsets, n)

    exact = (truth == pred).all(axis=1)  # (N,) bool
    moving = truth[:, 0] != STOP  # (N,) truth is not all stop
    low, high = binomial_interval(exact, confidence)
    metrics: dict[str, float] = {
        "n": int(n),
        "n_moving": int(moving.sum()),
        "exact": _share(exact),
        "exact_moving": _share(exact[moving]),
        "exact_ci_low": low,
        "exact_ci_high": high,
    }

    worst_rank = knear_rank_table()[truth, pred].max(axis=1)  # (N,) the loosest step decides
    for k in KNEAR_KS:
        metrics[f"knear_{k}"] = _share(worst_rank <= k)

    dist = edit_distance(truth, pred)  # (N,)
    for k in EDIT_KS:
        metrics[f"edit_{k}"] = _share(dist <= k)

    counts, shares = _grouped_exact(exact, sequence_length(truth), SEQUENCE_LENGTH + 1)  # index = length
    for length in LENGTHS:
        metrics[f"exact_len{length}"] = float(shares[length])
    for length in LENGTHS:
        metrics[f"n_len{length}"] = int(counts[length])

    if checked is not None:
        metrics.update(_outcome_metrics(pred, checked, n))

    if cats is not None:
        names, groups = np.unique(cats, return_inverse=True)  # names sorted
        counts, shares = _grouped_exact(exact, groups.ravel(), len(names))
        for name, share in zip(names, shares):
            metrics[f"exact_cat/{name}"] = float(share)
        for name, count in zip(names, counts):
            metrics[f"n_cat/{name}"] = int(count)

    for name, mask in (masks or {}).items():
        if not mask.any():
            metrics[f"{name}/n"] = 0
            continue
        part = evaluate(truth[mask], pred[mask], outcomes=None if checked is None else checked.select(mask),
                        confidence=confidence)
        metrics.update({f"{name}/{key}": value for key, value in part.items()})
    return metrics


def metric_names() -> list[str]:
    """The keys ``evaluate`` always returns (per-category keys come on top when categories are given)."""
    names = ["n", "n_moving", "exact", "exact_moving", "exact_ci_low", "exact_ci_high"]
    names += [f"knear_{k}" for k in KNEAR_KS] + [f"edit_{k}" for k in EDIT_KS]
    names += [f"exact_len{length}" for length in LENGTHS] + [f"n_len{length}" for length in LENGTHS]
    return names


class Evaluator:
    """``Evaluator(confidence).eval(y_true, y_pred, categories=None, *, outcomes=None, subsets=None) -> dict``
    (OGB / PHYRE style)."""

    expected_input_format = EXPECTED_INPUT_FORMAT
    expected_output_format = EXPECTED_OUTPUT_FORMAT

    def __init__(self, confidence: float = CONFIDENCE):
        if not 0.0 < confidence < 1.0:
            raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
        self.confidence = confidence  # coverage of the exact interval

    def eval(self, y_true, y_pred, categories=None, *, outcomes: Outcomes | None = None,
             subsets: dict[str, np.ndarray] | None = None) -> dict[str, float]:
        """All metrics for ``(N, 6)`` label arrays; see ``expected_input_format`` and the module docstring."""
        return evaluate(y_true, y_pred, categories, outcomes=outcomes, subsets=subsets, confidence=self.confidence)

    def __repr__(self) -> str:
        return f"Evaluator(confidence={self.confidence})"


# --------------------------------------------------------------------------------------------------------
# The trivial baseline every model must beat
# --------------------------------------------------------------------------------------------------------


def most_frequent_sequence(train_labels) -> np.ndarray:
    """The most common terminated training sequence ``(6,)``; ties go to the lexicographically smallest."""
    labels = terminate(check_labels(train_labels, "train_labels"))  # (M, 6)
    patterns, counts = np.unique(labels, axis=0, return_counts=True)  # patterns sorted lexicographically
    return patterns[int(np.argmax(counts))]  # argmax takes the first of tied maxima

