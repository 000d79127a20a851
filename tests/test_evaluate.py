"""Evaluator metrics on hand-computed cases (in the manner of PHYRE's metrics_test.py), input checks, and a
comparison against a slow pure-Python reference on random data."""

from __future__ import annotations

import math
import warnings
from collections import Counter

import numpy as np
import pandas as pd
import pytest

from benchmark.errors import PredictionsError
from benchmark.eval.metrics import (
    EDIT_KS,
    KNEAR_KS,
    LENGTHS,
    Evaluator,
    binomial_interval,
    edit_distance,
    evaluate,
    knear_rank_table,
    knear_table,
    metric_names,
    most_frequent_sequence,
)
from benchmark.eval.predictions import PRED_COLUMNS, match_predictions
from benchmark.labels.directions import DIRECTIONS, STOP

S = STOP  # 17


def seq(*labels: int) -> list[int]:
    """One stored sequence: the labels given, padded with stop to 6."""
    return list(labels) + [S] * (6 - len(labels))


def run(truth, pred, **kwargs) -> dict:
    return evaluate(np.array(truth, dtype=np.int64), np.array(pred, dtype=np.int64), **kwargs)


def same(a: dict, b: dict) -> bool:
    """Metric dicts equal, keys in the same order, NaN equal to NaN."""
    return list(a) == list(b) and all(
        x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a.values(), b.values())
    )


# ----------------------------------------------------------------------------------------------------------
# k-nearest directions, by hand from the geometry
# ----------------------------------------------------------------------------------------------------------


def knear_set(t: int, k: int) -> set[int]:
    return set(np.flatnonzero(knear_table(k)[t]).tolist())


def test_knear_sets_of_class_0_by_hand():
    # Class 0 is horizontal at azimuth 0: (1, 0, 0). Angles to it:
    #   1 and 7 (horizontal, azimuth +-45):            cos = cos 45 = 0.707      -> 45 deg
    #   8 (azimuth 0, 45 deg below): (c, 0, -c), c=0.707: cos = c = 0.707        -> 45 deg
    #   9 and 15 (azimuth +-45, below): cos = c * cos 45 = 0.5                   -> 60 deg
    #   2, 6, 10, 14, 16:                                cos = 0                  -> 90 deg
    # So the order is 0 | 1, 7, 8 (45, tie -> lower index first) | 9, 15 (60) | ...
    assert knear_set(0, 0) == {0}
    assert knear_set(0, 1) == {0, 1}  # the 45-degree tie {1, 7, 8} goes to the lowest index, 1
    assert knear_set(0, 2) == {0, 1, 7}
    assert knear_set(0, 3) == {0, 1, 7, 8}
    assert knear_set(0, 4) == {0, 1, 7, 8, 9}  # 60-degree tie {9, 15} -> 9


def test_knear_sets_of_a_downward_class_by_hand():
    # Class 8 = (c, 0, -c). Angles: 9 and 15 = (c cos45, +-c sin45, -c): cos = 0.5*0.707 + 0.5 = 0.854 -> 31.4 deg;
    # 0 = (1,0,0) and 16 = (0,0,-1): cos = c = 0.707 -> 45 deg.
    assert knear_set(8, 1) == {8, 9}
    assert knear_set(8, 2) == {8, 9, 15}
    assert knear_set(8, 4) == {8, 9, 15, 0, 16}
    # Class 16 = straight down: the eight 45-degree-below classes 8..15 are all at 45 deg -> lowest first.
    assert knear_set(16, 1) == {16, 8}
    assert knear_set(16, 4) == {16, 8, 9, 10, 11}


def test_knear_table_sizes_and_stop():
    for k in KNEAR_KS:
        table = knear_table(k)
        assert table.shape == (18, 18) and table.dtype == bool
        assert (table[:17, :17].sum(axis=1) == k + 1).all()  # every direction: exactly k + 1 neighbours
        assert table[S].tolist() == [False] * 17 + [True]  # stop matches only stop
        assert not table[:17, S].any()  # no direction matches stop
    rank = knear_rank_table()
    assert (np.diag(rank) == 0).all()
    # The angle order is consistent with the geometry: rank increases with angle along each row.
    cos = DIRECTIONS @ DIRECTIONS.T
    for t in range(17):
        order = np.argsort(rank[t, :17])
        assert np.all(np.diff(np.round(cos[t, order], 9)) <= 0)


def test_knear_table_rejects_bad_k():
    with pytest.raises(ValueError, match="k must be an integer"):
        knear_table(17)
    with pytest.raises(ValueError, match="k must be an integer"):
        knear_table(1.0)


def test_knear_sequences():
    truth = [seq(0, 0), seq(0, 0), seq(0, 0), seq(0), seq(16, 8)]
    pred = [
        seq(1, 0),  # step 1: 1 is 0's nearest (k >= 1)
        seq(7, 0),  # 7 is 0's second nearest (k >= 2)
        seq(0, 9),  # 9 is 0's fourth nearest (k >= 4)
        seq(0, 0),  # length mismatch: never right, whatever k
        seq(11, 15),  # 11 is 16's fourth nearest, 15 is 8's second nearest -> k >= 4
    ]
    m = run(truth, pred)
    assert m["knear_0"] == 0.0
    assert m["knear_1"] == pytest.approx(1 / 5)
    assert m["knear_2"] == pytest.approx(2 / 5)
    assert m["knear_3"] == pytest.approx(2 / 5)
    assert m["knear_4"] == pytest.approx(4 / 5)


def test_knear_length_mismatch_and_stop_fail():
    # A prediction that stops early or goes on fails at every k; so does a direction predicted for no motion.
    truth = [seq(0, 0), seq(0), seq()]
    pred = [seq(0), seq(0, 1), seq(0)]
    m = run(truth, pred)
    assert all(m[f"knear_{k}"] == 0.0 for k in KNEAR_KS)
    # Six moves vs five moves and a stop: same paper length (6) but stop vs direction at the last step.
    m = run([[0] * 6], [seq(0, 0, 0, 0, 0)])
    assert m["knear_4"] == 0.0


# ----------------------------------------------------------------------------------------------------------
# exact, stop handling, moving only
# ----------------------------------------------------------------------------------------------------------


def test_labels_after_first_stop_are_ignored():
    truth = [[3, S, 5, 5, 5, 5], [S, 2, 2, 2, 2, 2]]
    pred = [[3, S, S, S, S, S], [S, S, S, S, S, 9]]
    m = run(truth, pred)
    assert m["exact"] == 1.0
    assert m["edit_0"] == 1.0 and m["knear_0"] == 1.0
    assert m["n_len2"] == 1 and m["n_len1"] == 1


def test_exact_and_exact_moving():
    truth = [seq(), seq(), seq(2), seq(2, 3), seq(4)]
    pred = [seq(), seq(1), seq(2), seq(2, 4), seq(4, 4)]
    m = run(truth, pred)
    # right: row 0 (stop = stop), row 2. Moving truths: rows 2, 3, 4 -> 1 of 3.
    assert m["n"] == 5 and m["n_moving"] == 3
    assert m["exact"] == pytest.approx(2 / 5)
    assert m["exact_moving"] == pytest.approx(1 / 3)
    assert m["knear_0"] == m["exact"] and m["edit_0"] == m["exact"]


def test_exact_moving_is_nan_without_moving_truths():
    m = run([seq(), seq()], [seq(), seq(1)])
    assert m["exact"] == 0.5
    assert m["n_moving"] == 0 and math.isnan(m["exact_moving"])


# ----------------------------------------------------------------------------------------------------------
# edit distance
# ----------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "a, b, expected",
    [
        (seq(0, 1, 2), seq(0, 1, 2), 0),
        (seq(0, 1, 2), seq(0, 5, 2), 1),  # substitution
        (seq(0, 2), seq(0, 1, 2), 1),  # insertion
        (seq(0, 1, 2), seq(0, 2), 1),  # deletion
        (seq(), seq(1, 2, 3), 3),  # empty vs non-empty: three insertions
        (seq(4, 4), seq(), 2),  # non-empty vs empty: two deletions
        (seq(), seq(), 0),  # no motion vs no motion
        (seq(0, 1), seq(1, 0), 2),  # a transposition costs two
        ([0, 1, 2, 3, 4, 5], seq(0, 6, 2, 4, 3), 3),  # "abcdef" -> "azced": sub b->z, delete d, sub f->d
        ([1] * 6, [2] * 6, 6),
        ([3, S, 1, 1, 1, 1], seq(3), 0),  # after the first stop nothing counts
    ],
)
def test_edit_distance_examples(a, b, expected):
    assert edit_distance(np.array(a), np.array(b)) == expected  # one sequence
    assert edit_distance(np.array([a, b]), np.array([b, a])).tolist() == [expected, expected]  # symmetric


def test_edit_k_shares():
    truth = [seq(0, 1, 2), seq(0, 1, 2), seq(), seq(1, 1, 1, 1, 1, 1)]
    pred = [seq(0, 1, 2), seq(0, 2), seq(5, 5, 5), [2] * 6]  # distances 0, 1, 3, 6
    m = run(truth, pred)
    assert [m[f"edit_{k}"] for k in EDIT_KS] == [0.25, 0.5, 0.5, 0.75, 0.75, 0.75]


# ----------------------------------------------------------------------------------------------------------
# exact binomial interval
# ----------------------------------------------------------------------------------------------------------


def test_exact_interval_is_clopper_pearson():
    # Clopper-Pearson from its definition: Beta quantiles (scipy.stats.beta), not binomtest
    from scipy.stats import beta

    rng = np.random.default_rng(3)
    truth = rng.integers(0, 18, size=(500, 6))
    pred = np.where(rng.random((500, 1)) < 0.3, truth, rng.integers(0, 18, size=(500, 6)))
    m = evaluate(truth, pred)
    k, n = round(m["exact"] * 500), 500
    assert m["exact_ci_low"] == pytest.approx(beta.ppf(0.025, k, n - k + 1), abs=1e-9)
    assert m["exact_ci_high"] == pytest.approx(beta.ppf(0.975, k + 1, n - k), abs=1e-9)
    assert m["exact_ci_low"] < m["exact"] < m["exact_ci_high"]
    assert same(Evaluator().eval(truth, pred), m)


def test_exact_interval_at_zero_and_all_right_has_width():
    # hand-worked: k = n gives [(alpha / 2) ** (1 / n), 1]; k = 0 gives [0, 1 - (alpha / 2) ** (1 / n)]
    assert binomial_interval(np.ones(10, dtype=bool)) == pytest.approx((0.025 ** 0.1, 1.0))
    assert binomial_interval(np.zeros(10, dtype=bool)) == pytest.approx((0.0, 1 - 0.025 ** 0.1))
    low, high = binomial_interval(np.ones(10, dtype=bool), confidence=0.5)
    assert low == pytest.approx(0.25 ** 0.1) and high == 1.0
    assert all(math.isnan(x) for x in binomial_interval(np.zeros(0, dtype=bool)))
    with pytest.raises(ValueError, match="confidence"):
        Evaluator(confidence=1.5)


# ----------------------------------------------------------------------------------------------------------
# per length, per category
# ----------------------------------------------------------------------------------------------------------


def test_per_length_numbers():
    truth = [seq(), seq(), seq(1), seq(1, 2), seq(1, 2), [3] * 6, seq(3, 3, 3, 3, 3)]
    pred = [seq(), seq(5), seq(1), seq(1, 2), seq(1), [3] * 6, [3] * 6]
    m = run(truth, pred)
    # lengths: 1, 1, 2, 3, 3, 6, 6 (five moves and a stop is also length 6)
    assert [m[f"n_len{length}"] for length in LENGTHS] == [2, 1, 2, 0, 0, 2]
    assert m["exact_len1"] == 0.5
    assert m["exact_len2"] == 1.0
    assert m["exact_len3"] == 0.5
    assert math.isnan(m["exact_len4"]) and math.isnan(m["exact_len5"])
    assert m["exact_len6"] == 0.5


def test_per_category_numbers():
    truth = [seq(1), seq(1), seq(2), seq(3), seq()]
    pred = [seq(1), seq(2), seq(2), seq(2), seq()]
    cats = np.array(["chair", "chair", "table", "table", "box"])
    m = run(truth, pred, categories=cats)
    assert m["n_cat/chair"] == 2 and m["exact_cat/chair"] == 0.5
    assert m["n_cat/table"] == 2 and m["exact_cat/table"] == 0.5
    assert m["n_cat/box"] == 1 and m["exact_cat/box"] == 1.0
    assert "exact_cat/bed" not in m
    assert same(run(truth, pred, categories=list(cats)), m)  # a list works too
    assert not any(key.startswith("n_cat/") for key in run(truth, pred))


def test_output_keys_and_types():
    m = run([seq(1)], [seq(1)])
    assert list(m) == metric_names()
    for key, value in m.items():
        if key.startswith("n"):
            assert type(value) is int, key
        else:
            assert type(value) is float and (math.isnan(value) or 0.0 <= value <= 1.0), key
    assert math.isnan(m["exact_len3"]) and m["exact_len2"] == 1.0
    assert "(N, 6)" in Evaluator.expected_input_format
    assert "exact_cat/{name}" in Evaluator.expected_output_format


# ----------------------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------------------


def test_wrong_shape():
    good = np.full((3, 6), S)
    with pytest.raises(ValueError, match=r"y_pred must be 2-D with shape \(N, 6\), got shape \(3, 5\)"):
        evaluate(good, np.full((3, 5), S))
    with pytest.raises(ValueError, match=r"y_true must be 2-D .* got shape \(6,\)"):
        evaluate(np.full(6, S), good)
    with pytest.raises(ValueError, match=r"y_true has no rows"):
        evaluate(np.zeros((0, 6), dtype=int), np.zeros((0, 6), dtype=int))


def test_mismatched_shapes():
    with pytest.raises(ValueError, match=r"same shape, got \(3, 6\) and \(4, 6\)"):
        evaluate(np.full((3, 6), S), np.full((4, 6), S))


def test_out_of_range_label_names_value_and_row():
    pred = np.full((5, 6), S)
    pred[3, 2] = 18
    pred[4, 0] = -1
    with pytest.raises(ValueError, match=r"y_pred has label 18 at row 3 \(column 2\); labels must be in 0\.\.17"):
        evaluate(np.full((5, 6), S), pred)
    truth = np.full((5, 6), S)
    truth[1, 5] = -1  # after the first stop, but still invalid: checks run before termination
    with pytest.raises(ValueError, match=r"y_true has label -1 at row 1"):
        evaluate(truth, np.full((5, 6), S))


def test_float_and_bool_dtypes_rejected():
    with pytest.raises(ValueError, match=r"y_pred must have an integer dtype .* got dtype float32"):
        evaluate(np.full((2, 6), S), np.full((2, 6), S, dtype=np.float32))
    with pytest.raises(ValueError, match=r"y_true must have an integer dtype .* got dtype bool"):
        evaluate(np.zeros((2, 6), dtype=bool), np.full((2, 6), S))


def test_bad_categories():
    with pytest.raises(ValueError, match=r"categories must be 1-D with one entry per row \(2,\), got shape \(3,\)"):
        evaluate(np.full((2, 6), S), np.full((2, 6), S), categories=["a", "b", "c"])


def test_torch_tensors_accepted():
    import torch

    truth = np.array([seq(1, 2), seq()])
    pred = np.array([seq(1, 2), seq(3)])
    m = evaluate(torch.as_tensor(truth), torch.as_tensor(pred))
    assert same(m, evaluate(truth, pred))
    with pytest.raises(ValueError, match="got dtype float32"):
        evaluate(torch.as_tensor(truth), torch.as_tensor(pred).float())


# ----------------------------------------------------------------------------------------------------------
# the most-frequent-sequence baseline
# ----------------------------------------------------------------------------------------------------------

def test_most_frequent_sequence_counts_terminated_sequences():
    train = np.array([seq(1, 2), [1, 2, S, 4, 4, 4], seq(3), seq(3), seq(1, 2, 2)])
    # [1, 2, S, 4, 4, 4] terminates to seq(1, 2): that pattern has 2 rows, seq(3) too -> tie goes to the
    # lexicographically smaller pattern, seq(1, 2).
    out = most_frequent_sequence(train)
    assert out.shape == (6,) and (out == np.array(seq(1, 2))).all()
    with pytest.raises(ValueError, match="train_labels must be 2-D"):
        most_frequent_sequence(np.array(seq(1)))


# ----------------------------------------------------------------------------------------------------------
# against a slow pure-Python reference
# ----------------------------------------------------------------------------------------------------------


def _ref_moves(row) -> list[int]:
    """Direction classes before the first stop."""
    out = []
    for label in row:
        if label == S:
            break
        out.append(int(label))
    return out


def _ref_neighbours(t: int) -> list[int]:
    """Directions sorted by angle to t (degrees via math.acos), ties to the lower index."""
    angle = [
        round(math.degrees(math.acos(max(-1.0, min(1.0, sum(x * y for x, y in zip(DIRECTIONS[t], DIRECTIONS[p])))))), 6)
        for p in range(17)
    ]
    return sorted(range(17), key=lambda p: (angle[p], p))


def _ref_levenshtein(a: list[int], b: list[int]) -> int:
    prev = list(range(len(b) + 1))
    for i, x in enumerate(a, 1):
        cur = [i]
        for j, y in enumerate(b, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (x != y)))
        prev = cur
    return prev[-1]


def _ref_evaluate(truth, pred, cats) -> dict:
    neighbours = {t: _ref_neighbours(t) for t in range(17)}
    n = len(truth)
    out: dict = {"n": n}
    exact, moving_exact, lengths = [], [], []
    knear = {k: 0 for k in KNEAR_KS}
    edit = {k: 0 for k in EDIT_KS}
    for t_row, p_row in zip(truth, pred):
        t, p = _ref_moves(t_row), _ref_moves(p_row)
        ok = t == p
        exact.append(ok)
        if t:
            moving_exact.append(ok)
        lengths.append(min(len(t) + 1, 6))
        for k in KNEAR_KS:
            if len(t) == len(p) and all(b in neighbours[a][: k + 1] for a, b in zip(t, p)):
                knear[k] += 1
        d = _ref_levenshtein(t, p)
        for k in EDIT_KS:
            edit[k] += d <= k
    out["n_moving"] = len(moving_exact)
    out["exact"] = sum(exact) / n
    out["exact_moving"] = sum(moving_exact) / len(moving_exact)
    out.update({f"knear_{k}": v / n for k, v in knear.items()})
    out.update({f"edit_{k}": v / n for k, v in edit.items()})
    for length in LENGTHS:
        hits = [e for e, l in zip(exact, lengths) if l == length]
        out[f"n_len{length}"] = len(hits)
        out[f"exact_len{length}"] = sum(hits) / len(hits) if hits else float("nan")
    for name, count in Counter(cats).items():
        out[f"n_cat/{name}"] = count
        out[f"exact_cat/{name}"] = sum(e for e, c in zip(exact, cats) if c == name) / count
    return out


def _random_sequences(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Truths of random length with junk after the first stop, and predictions near them."""
    truth = rng.integers(0, 17, size=(n, 6))
    moves = rng.integers(0, 7, size=n)  # 0..6 moving steps
    stop_at = np.arange(6) == np.minimum(moves, 5)[:, None]
    truth[stop_at & (moves < 6)[:, None]] = S  # the first stop; what follows it is junk to ignore
    pred = truth.copy()
    nudge = rng.random((n, 6)) < 0.15  # some steps to a random direction
    pred[nudge] = rng.integers(0, 17, size=nudge.sum())
    neighbour = rng.random((n, 6)) < 0.15  # some steps to one of the 4 nearest directions
    rank = knear_rank_table()
    for r, c in zip(*np.nonzero(neighbour)):
        if pred[r, c] != S:
            pred[r, c] = int(np.flatnonzero(rank[pred[r, c]] == rng.integers(1, 5))[0])
    restop = rng.random(n) < 0.1  # some predictions stop at a random step
    pred[restop, rng.integers(0, 6, size=restop.sum())] = S
    return truth, pred


def test_matches_pure_python_reference_on_random_data():
    rng = np.random.default_rng(0)
    truth, pred = _random_sequences(rng, 3000)
    cats = rng.choice(["chair", "table", "box", "sofa"], size=3000)
    got = evaluate(truth, pred, cats)
    want = _ref_evaluate(truth.tolist(), pred.tolist(), cats.tolist())
    assert 0.05 < got["exact"] < 0.95 and got["knear_0"] < got["knear_4"]  # the data exercises the metrics
    for key, value in want.items():
        if isinstance(value, float) and math.isnan(value):
            assert math.isnan(got[key]), key
        else:
            assert got[key] == pytest.approx(value, abs=1e-12), key
    assert set(got) - set(want) == {"exact_ci_low", "exact_ci_high"}


def test_edit_distance_matches_reference_on_random_data():
    rng = np.random.default_rng(1)
    a, b = _random_sequences(rng, 2000)
    b[:1000] = rng.permutation(a[:1000])  # unrelated pairs too
    got = edit_distance(a, b)
    want = [_ref_levenshtein(_ref_moves(x), _ref_moves(y)) for x, y in zip(a.tolist(), b.tolist())]
    assert got.tolist() == want


def test_a_huge_float_prediction_is_refused_naming_it_without_a_cast_warning():
    test = pd.DataFrame({"push_id": ["a", "b"]})
    df = pd.DataFrame({"push_id": ["a", "b"], **{c: [1.0, 17.0] for c in PRED_COLUMNS}})
    assert match_predictions(df, test, "p.csv").tolist() == [[1] * 6, [17] * 6]  # integral floats are accepted
    df.loc[1, "pred_3"] = 1e30
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "invalid value encountered in cast" would be an error here
        with pytest.raises(PredictionsError, match=r"p\.csv: .*0\.\.17, got 1e\+30"):
            match_predictions(df, test, "p.csv")
