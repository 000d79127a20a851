"""Outcome-distribution metrics (expected / ceiling / normalised exact), push subsets, the alignment of the outcome
table by push id, the input checks, and ``score_predictions`` on a small hand-made dataset folder. Every expected
number is worked out by hand in the test."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from benchmark.data.format import FORMAT_VERSION, PUSH_COLUMNS
from benchmark.eval.metrics import OUTCOME_METRICS, Evaluator, evaluate, metric_names
from benchmark.eval.outcomes import (
    OUTCOMES_FILE,
    Outcomes,
    evaluation_inputs,
    load_outcomes,
    outcomes_of,
    push_subsets,
)
from benchmark.labels.directions import STOP

S = STOP  # 17
MLFLOW_NAME = re.compile(r"[A-Za-z0-9_\-. /]+")  # the characters MLflow accepts in a metric name


def seq(*labels: int) -> list[int]:
    """One stored sequence: the labels given, padded with stop to 6."""
    return list(labels) + [S] * (6 - len(labels))


def arr(*rows) -> np.ndarray:
    return np.array(rows, dtype=np.int64)


def outcomes(*entries) -> Outcomes:
    """Outcomes from (row, sequence, share) triples."""
    return Outcomes(np.array([e[0] for e in entries], dtype=np.int64), arr(*[e[1] for e in entries]),
                    np.array([e[2] for e in entries], dtype=np.float64))


def outcome_table(rows) -> pd.DataFrame:
    """The long outcome table from (push_id, sequence, count) rows, in the stored dtypes."""
    out = pd.DataFrame({"push_id": [r[0] for r in rows]})
    for t in range(6):
        out[f"label_{t}"] = np.array([r[1][t] for r in rows], dtype=np.int8)
    out["count"] = np.array([r[2] for r in rows], dtype=np.int32)
    return out


def nan_or_equal(a, b) -> bool:
    return (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b)) or a == b


# ----------------------------------------------------------------------------------------------------------
# expected, ceiling and normalised exact
# ----------------------------------------------------------------------------------------------------------


def test_the_docstring_example_and_a_push_without_distribution():
    # K = 4. Push 0 came out (3) 3 times and (4) once; push 1 (stop) twice and (5, 5) twice; push 2 has none.
    truth = arr(seq(3), seq(), seq(1))
    pred = arr(seq(3), seq(7), seq(2))
    o = outcomes((0, seq(3), 3 / 4), (0, seq(4), 1 / 4), (1, seq(), 2 / 4), (1, seq(5, 5), 2 / 4))
    m = evaluate(truth, pred, outcomes=o)
    # push 0: the prediction came out 3/4 of the time, the best 3/4; push 1: 0 and 2/4; push 2 left out
    assert m["n_outcomes"] == 2 and type(m["n_outcomes"]) is int
    assert m["expected_exact"] == pytest.approx((0.75 + 0.0) / 2)  # 0.375
    assert m["ceiling_exact"] == pytest.approx((0.75 + 0.5) / 2)  # 0.625
    assert m["normalised_exact"] == pytest.approx(0.375 / 0.625)  # 0.6
    # the label metrics are untouched: exact on the stored labels is 1 of 3
    assert m["exact"] == pytest.approx(1 / 3)
    plain = evaluate(truth, pred)
    assert list(m) == [*metric_names(), *OUTCOME_METRICS]
    assert all(nan_or_equal(m[k], v) for k, v in plain.items())
    assert Evaluator().eval(truth, pred, outcomes=o)["expected_exact"] == pytest.approx(0.375)


def test_three_pushes_k5():
    # push 0: (1, 2) x2, (1) x2, (0) x1; predicted (1, 2): 2/5, best 2/5
    # push 1: (stop) x5; predicted stop: 1, best 1
    # push 2: (6, 6, 6) x3, (6, 6) x2; predicted (6, 6): 2/5, best 3/5
    o = outcomes((0, seq(1, 2), 0.4), (0, seq(1), 0.4), (0, seq(0), 0.2), (1, seq(), 1.0),
                 (2, seq(6, 6, 6), 0.6), (2, seq(6, 6), 0.4))
    pred = arr(seq(1, 2), seq(), seq(6, 6))
    m = evaluate(pred, pred, outcomes=o)
    assert m["n_outcomes"] == 3
    assert m["expected_exact"] == pytest.approx((0.4 + 1.0 + 0.4) / 3)  # 0.6
    assert m["ceiling_exact"] == pytest.approx((0.4 + 1.0 + 0.6) / 3)  # 2/3
    assert m["normalised_exact"] == pytest.approx(0.6 / (2 / 3))  # 0.9
    best = arr(seq(1, 2), seq(), seq(6, 6, 6))  # the most likely outcome of every push scores the ceiling
    m = evaluate(pred, best, outcomes=o)
    assert m["expected_exact"] == pytest.approx(2 / 3) and m["normalised_exact"] == pytest.approx(1.0)


def test_labels_after_the_first_stop_are_ignored():
    # the prediction's and the outcomes' labels after their first stop do not count; the two entries of push 1
    # are the same sequence (4) once terminated, so its best outcome has share 1, not 1/2
    o = outcomes((0, [1, 2, S, 5, 5, 5], 0.25), (0, seq(1), 0.75), (1, [4, S, 1, 1, 1, 1], 0.5), (1, seq(4), 0.5))
    pred = arr([1, 2, S, 9, 9, 9], [4, S, 3, 3, 3, 3])
    m = evaluate(arr(seq(1), seq(4)), pred, outcomes=o)
    assert m["expected_exact"] == pytest.approx((0.25 + 1.0) / 2)
    assert m["ceiling_exact"] == pytest.approx((0.75 + 1.0) / 2)


def test_no_push_with_a_distribution_gives_nan():
    empty = Outcomes(np.zeros(0, np.int64), np.zeros((0, 6), np.int64), np.zeros(0))
    m = evaluate(arr(seq(1)), arr(seq(1)), outcomes=empty)
    assert m["n_outcomes"] == 0
    assert all(math.isnan(m[k]) for k in ("expected_exact", "ceiling_exact", "normalised_exact"))
    assert not any(k in evaluate(arr(seq(1)), arr(seq(1))) for k in OUTCOME_METRICS)  # none without outcomes


# ----------------------------------------------------------------------------------------------------------
# subsets
# ----------------------------------------------------------------------------------------------------------


def test_subsets_report_every_metric_of_their_pushes():
    truth = arr(seq(1), seq(2), seq(3), seq())
    pred = arr(seq(1), seq(5), seq(3), seq(4))  # right, wrong, right, wrong
    o = outcomes((0, seq(1), 0.5), (0, seq(2), 0.5), (2, seq(3), 1.0), (3, seq(4), 0.25), (3, seq(), 0.75))
    subsets = {"scene_decided": np.array([True, True, False, False]),
               "free": np.array([False, False, True, True]),
               "event/fell": np.zeros(4, dtype=bool)}
    cats = np.array(["chair", "chair", "box", "box"])
    m = evaluate(truth, pred, cats, outcomes=o, subsets=subsets)

    # scene_decided = pushes 0, 1: exact 1/2; only push 0 has a distribution: expected 1/2, ceiling 1/2
    assert m["scene_decided/n"] == 2 and m["scene_decided/exact"] == 0.5
    assert m["scene_decided/n_outcomes"] == 1
    assert m["scene_decided/expected_exact"] == pytest.approx(0.5)
    assert m["scene_decided/ceiling_exact"] == pytest.approx(0.5)
    assert m["scene_decided/normalised_exact"] == pytest.approx(1.0)
    # free = pushes 2, 3: exact 1/2 (push 3's truth is stop: n_moving 1, exact_moving 1);
    # expected (1 + 1/4) / 2, ceiling (1 + 3/4) / 2
    assert m["free/n"] == 2 and m["free/exact"] == 0.5 and m["free/n_moving"] == 1 and m["free/exact_moving"] == 1.0
    assert m["free/expected_exact"] == pytest.approx(0.625)
    assert m["free/ceiling_exact"] == pytest.approx(0.875)
    assert m["free/normalised_exact"] == pytest.approx(0.625 / 0.875)
    # an empty subset gives its count alone
    assert [k for k in m if k.startswith("event/fell/")] == ["event/fell/n"] and m["event/fell/n"] == 0
    # every metric of a subset, but no per-category or nested keys; the whole set keeps its categories
    assert [k[len("free/"):] for k in m if k.startswith("free/")] == [*metric_names(), *OUTCOME_METRICS]
    assert m["exact_cat/chair"] == 0.5 and not any("/exact_cat/" in k for k in m)
    assert all(MLFLOW_NAME.fullmatch(f"test/{k}") for k in m)
    assert Evaluator().eval(truth, pred, subsets=subsets)["free/exact"] == 0.5


def test_subsets_without_outcomes_have_no_outcome_keys():
    m = evaluate(arr(seq(1), seq(2)), arr(seq(1), seq(1)), subsets={"free": np.array([False, True])})
    assert m["free/n"] == 1 and m["free/exact"] == 0.0
    assert "free/expected_exact" not in m and "expected_exact" not in m


def test_push_subsets_from_the_push_table_columns():
    table = pd.DataFrame({"push_id": ["a", "b", "c"], "scene_decided": [True, False, False],
                          "moved": [True, True, False], "touched_wall": [True, False, False],
                          "touched_object": [False, True, False], "fell": [False, False, False],
                          "toppled": [False, True, False]})
    masks = push_subsets(table)
    assert list(masks) == ["scene_decided", "free", "event/touched_wall", "event/touched_object", "event/fell",
                           "event/toppled", "event/still"]
    expected = {"scene_decided": [1, 0, 0], "free": [0, 1, 1], "event/touched_wall": [1, 0, 0],
                "event/touched_object": [0, 1, 0], "event/fell": [0, 0, 0], "event/toppled": [0, 1, 0],
                "event/still": [0, 0, 1]}
    for name, mask in masks.items():
        assert mask.dtype == np.bool_ and mask.tolist() == [bool(v) for v in expected[name]], name
    assert list(push_subsets(table[["push_id", "moved"]])) == ["event/still"]  # only the columns present
    assert push_subsets(table[["push_id"]]) == {}
    # a missing value puts the push in neither scene_decided nor free
    nullable = pd.DataFrame({"scene_decided": pd.array([True, None, False], dtype="boolean")})
    masks = push_subsets(nullable)
    assert masks["scene_decided"].tolist() == [True, False, False] and masks["free"].tolist() == [False, False, True]


# ----------------------------------------------------------------------------------------------------------
# alignment of the outcome table
# ----------------------------------------------------------------------------------------------------------


def test_outcomes_of_aligns_by_push_id():
    test = pd.DataFrame({"push_id": ["a", "b", "c"]})
    long = outcome_table([("c", seq(2), 1), ("v", seq(9), 4), ("a", seq(1, 1), 3), ("c", seq(3), 3),
                          ("a", seq(0), 1), ("c", [2, S, 5, 5, 5, 5], 0)])  # v: not a test push; a zero count
    o = outcomes_of(test, long.sample(frac=1.0, random_state=3))
    got = sorted(zip(o.row.tolist(), map(tuple, o.sequences.tolist()), o.share.tolist()))
    assert got == [(0, tuple(seq(0)), 0.25), (0, tuple(seq(1, 1)), 0.75), (2, tuple(seq(2)), 0.25),
                   (2, tuple(seq(3)), 0.75)]  # b has no rows: no entries
    assert o.row.dtype == np.int64 and o.sequences.dtype == np.int64 and o.share.dtype == np.float64
    # with predictions: a (1, 1) -> 3/4 of 4, c (2) -> 1/4; best 3/4 each
    m = evaluate(arr(seq(), seq(), seq()), arr(seq(1, 1), seq(5), seq(2)), outcomes=o)
    assert m["n_outcomes"] == 2
    assert m["expected_exact"] == pytest.approx((0.75 + 0.25) / 2)
    assert m["ceiling_exact"] == pytest.approx(0.75)
    # the test table's order decides the rows
    o = outcomes_of(test.iloc[::-1], long)
    assert sorted(set(o.row.tolist())) == [0, 2] and o.share[o.row == 0].sum() == pytest.approx(1.0)
    assert sorted(map(tuple, o.sequences[o.row == 0].tolist())) == [tuple(seq(2)), tuple(seq(3))]  # c first now
    assert outcomes_of(test, None) is None and outcomes_of(test, long.iloc[:0]) is None


def test_outcomes_of_merges_sequences_equal_once_terminated():
    test = pd.DataFrame({"push_id": ["a"]})
    o = outcomes_of(test, outcome_table([("a", [4, S, 1, 1, 1, 1], 1), ("a", seq(4), 1), ("a", seq(5), 2)]))
    assert sorted(zip(map(tuple, o.sequences.tolist()), o.share.tolist())) == [(tuple(seq(4)), 0.5),
                                                                                (tuple(seq(5)), 0.5)]


def test_outcomes_of_refuses_bad_tables():
    test = pd.DataFrame({"push_id": ["a", "b"]})
    with pytest.raises(ValueError, match=r"outcome_table lacks column\(s\) count"):
        outcomes_of(test, outcome_table([("a", seq(1), 4)]).drop(columns="count"))
    with pytest.raises(ValueError, match=r"outcome_table has count -1.0 for push 'b'"):
        outcomes_of(test, outcome_table([("a", seq(1), 4), ("b", seq(1), -1)]))
    with pytest.raises(ValueError, match=r"outcome_table has label 18 in column label_2 for push 'a'"):
        outcomes_of(test, outcome_table([("a", [1, 1, 18, S, S, S], 4)]))
    with pytest.raises(ValueError, match=r"test_table has 1 duplicated push ids"):
        outcomes_of(pd.DataFrame({"push_id": ["a", "a"]}), outcome_table([("a", seq(1), 4)]))


# ----------------------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------------------


def test_bad_outcomes_and_subsets_raise_naming_the_argument_and_value():
    truth = pred = arr(seq(1), seq(2), seq(3))
    with pytest.raises(ValueError, match=r"outcomes.row has index 5 at entry 1; indices must be in 0\.\.2"):
        evaluate(truth, pred, outcomes=outcomes((0, seq(1), 1.0), (5, seq(1), 1.0)))
    with pytest.raises(ValueError, match=r"outcomes.row has index -1 at entry 0"):
        evaluate(truth, pred, outcomes=outcomes((-1, seq(1), 1.0)))
    with pytest.raises(ValueError, match=r"outcomes.share of row 1 sums to 0.9; the shares of a push must sum to 1"):
        evaluate(truth, pred, outcomes=outcomes((0, seq(1), 1.0), (1, seq(1), 0.5), (1, seq(2), 0.4)))
    evaluate(truth, pred, outcomes=outcomes((1, seq(1), 0.5), (1, seq(2), 0.5 + 5e-7)))  # within 1e-6
    with pytest.raises(ValueError, match=r"outcomes.share has share -0.5 at entry 1 \(row 0\)"):
        evaluate(truth, pred, outcomes=outcomes((0, seq(1), 1.5), (0, seq(2), -0.5)))
    with pytest.raises(ValueError, match=r"outcomes.sequences has label 18 at row 0 \(column 1\)"):
        evaluate(truth, pred, outcomes=outcomes((0, [1, 18, S, S, S, S], 1.0)))
    with pytest.raises(ValueError, match=r"outcomes.sequences must have shape \(M, 6\) with M = 1"):
        evaluate(truth, pred, outcomes=Outcomes(np.array([0]), np.full((1, 5), S), np.array([1.0])))
    with pytest.raises(ValueError, match=r"outcomes.row must be 1-D with an integer dtype, got shape \(1,\) and "
                                         r"dtype float64"):
        evaluate(truth, pred, outcomes=Outcomes(np.array([0.0]), np.full((1, 6), S), np.array([1.0])))
    with pytest.raises(ValueError, match=r"outcomes must be an Outcomes .* got dict"):
        evaluate(truth, pred, outcomes={"row": [0]})

    with pytest.raises(ValueError, match=r"subsets\['free'\] must be 1-D with one entry per row \(3,\), got shape "
                                         r"\(2,\)"):
        evaluate(truth, pred, subsets={"free": np.array([True, False])})
    with pytest.raises(ValueError, match=r"subsets\['free'\] must have dtype bool, got dtype int64"):
        evaluate(truth, pred, subsets={"free": np.array([1, 0, 1])})
    with pytest.raises(ValueError, match=r"subsets has name 'bad:name'"):
        evaluate(truth, pred, subsets={"bad:name": np.ones(3, dtype=bool)})
    with pytest.raises(ValueError, match=r"subsets must be a dict"):
        evaluate(truth, pred, subsets=[np.ones(3, dtype=bool)])


def test_large_inputs_are_vectorised():
    # N = 10^4 pushes, M = 10^5 entries: the outcome metrics and 7 subsets add well under a second
    import time

    rng = np.random.default_rng(0)
    n, k = 10_000, 10
    row = np.repeat(np.arange(n), k)
    sequences = np.where(rng.random((n * k, 6)) < 0.7, rng.integers(0, 3, (n * k, 6)), S)
    o = Outcomes(row, sequences, np.full(n * k, 1.0 / k))
    truth = np.where(rng.random((n, 6)) < 0.7, rng.integers(0, 3, (n, 6)), S)
    masks = {f"s{i}": rng.random(n) < 0.5 for i in range(7)}
    evaluate(truth[:10], truth[:10])  # imports (scipy) outside the timing
    t0 = time.perf_counter()
    evaluate(truth, truth, outcomes=o)
    outcome_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    evaluate(truth, truth)
    plain_s = time.perf_counter() - t0
    assert outcome_s - plain_s < 1.0
    m = evaluate(truth, truth, outcomes=o, subsets=masks)
    assert m["n_outcomes"] == n and all(m[f"s{i}/n"] == masks[f"s{i}"].sum() for i in range(7))


# ----------------------------------------------------------------------------------------------------------
# a hand-made dataset folder, scored end to end
# ----------------------------------------------------------------------------------------------------------


def write_dataset(folder, *, with_outcomes: bool = True):
    """A tiny dataset folder: 3 train pushes (all (2)), 1 val and 3 test pushes, azimuth 90 (class 2), level 0.

    Test truths: t0 (2, 2), t1 (2), t2 stop. Outcomes (K = 4): t0 (2, 2) x1, (2, 2, 2) x3; t1 (2) x2, (3) x2;
    t2 none; the val push v0 (5) x4."""
    ids = ["r0", "r1", "r2", "v0", "t0", "t1", "t2"]
    splits = ["train"] * 3 + ["val"] + ["test"] * 3
    labels = [seq(2), seq(2), seq(2), seq(5), seq(2, 2), seq(2), seq()]
    n = len(ids)
    strings = {"push_id": ids, "scene_id": ["s"] * n, "object_id": ["o"] * n, "category": ["chair"] * n,
               "split": splits, "rgb_path": ["x.png"] * n, "depth_path": ["x.png"] * n}
    columns = {}
    for col in PUSH_COLUMNS:  # every column the reader asks for; the ones the rules read get real values
        if col in strings:
            columns[col] = strings[col]
        elif col.startswith("label_"):
            columns[col] = np.array([s[int(col[-1])] for s in labels], dtype=np.int8)
        elif col == "azimuth_deg":
            columns[col] = np.full(n, 90.0)
        elif col == "force_y":
            columns[col] = np.ones(n)
        elif col == "velocities":
            columns[col] = [[0.0] * 18] * n
        else:
            columns[col] = np.zeros(n, dtype=np.int32)
    if with_outcomes:
        columns.update({"n_outcomes": np.array([0, 0, 0, 4, 4, 4, 0], dtype=np.int32),
                        "scene_decided": np.array([0, 0, 0, 0, 1, 0, 0], dtype=bool),
                        "moved": np.array([1, 1, 1, 1, 1, 1, 0], dtype=bool),
                        "touched_wall": np.array([0, 0, 0, 0, 1, 0, 0], dtype=bool),
                        **{c: np.zeros(n, dtype=bool) for c in ("touched_object", "fell", "toppled")}})
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "manifest.json").write_text(json.dumps({"format_version": FORMAT_VERSION, "checksum": "x"}))
    pd.DataFrame(columns).to_parquet(folder / "pushes.parquet", index=False)
    if with_outcomes:
        outcome_table([("t1", seq(3), 2), ("v0", seq(5), 4), ("t0", seq(2, 2, 2), 3), ("t1", seq(2), 2),
                       ("t0", seq(2, 2), 1)]).to_parquet(folder / OUTCOMES_FILE, index=False)
    predictions = folder / "predictions.csv"
    pd.DataFrame({"push_id": ["t2", "t0", "t1"], **{f"pred_{t}": [s[t] for s in (seq(), seq(2, 2, 2), seq(3))]
                                                      for t in range(6)}}).to_csv(predictions, index=False)
    return predictions


def test_score_predictions_on_a_hand_made_dataset(tmp_path):
    from benchmark.eval.predictions import score_predictions, summary_table

    data = tmp_path / "data"
    predictions = write_dataset(data)
    scores = score_predictions(data, predictions, verify=False)
    m = scores["predictions"]
    # exact on the stored labels: only t2 (stop = stop); t0 (2, 2, 2) came out 3/4, t1 (3) 2/4; best 3/4 and 2/4
    assert m["n"] == 3 and m["exact"] == pytest.approx(1 / 3)
    assert m["n_outcomes"] == 2
    assert m["expected_exact"] == pytest.approx((0.75 + 0.5) / 2)
    assert m["ceiling_exact"] == pytest.approx((0.75 + 0.5) / 2)
    assert m["normalised_exact"] == pytest.approx(1.0)
    # scene_decided = t0; free = t1, t2 (only t1 has a distribution); event/still = t2; event/fell empty
    assert m["scene_decided/n"] == 1 and m["scene_decided/expected_exact"] == pytest.approx(0.75)
    assert m["free/n"] == 2 and m["free/exact"] == 0.5 and m["free/expected_exact"] == pytest.approx(0.5)
    assert m["event/touched_wall/n"] == 1 and m["event/still/exact"] == 1.0 and m["event/still/n_outcomes"] == 0
    assert math.isnan(m["event/still/expected_exact"]) and m["event/fell/n"] == 0
    # the floors predict (2) everywhere (the training split's only sequence; azimuth 90 once at level 0):
    # t0 0, t1 2/4
    for floor in ("most_frequent", "force_direction"):
        assert scores[floor]["expected_exact"] == pytest.approx(0.25), floor
        assert scores[floor]["normalised_exact"] == pytest.approx(0.25 / 0.625), floor
        assert scores[floor]["free/expected_exact"] == pytest.approx(0.5), floor
    assert all(MLFLOW_NAME.fullmatch(f"floor/{name}/{k}") for name, s in scores.items() for k in s)
    table = summary_table(scores)
    assert table.loc["expected_exact", "predictions"] == 62.5 and table.loc["normalised_exact", "most_frequent"] == 40.0
    kwargs = evaluation_inputs(data, pd.read_parquet(data / "pushes.parquet").query("split == 'test'"))
    assert kwargs["outcomes"] is not None and list(kwargs["subsets"])[:2] == ["scene_decided", "free"]


def test_a_dataset_without_outcomes_is_scored_as_before(tmp_path):
    from benchmark.eval.predictions import SUMMARY_KEYS, score_predictions, summary_table

    data = tmp_path / "old"
    predictions = write_dataset(data, with_outcomes=False)
    assert load_outcomes(data) is None
    scores = score_predictions(data, predictions, verify=False)
    keys = list(scores["predictions"])
    assert keys[:len(metric_names()) + 2] == [*metric_names(), "exact_cat/chair", "n_cat/chair"]
    assert not any(k.split("/")[-1] in OUTCOME_METRICS for s in scores.values() for k in s)  # subsets: label metrics
    table = summary_table(scores)
    assert "expected_exact" not in table.index and list(table.index) == [k for k in SUMMARY_KEYS
                                                                           if k not in OUTCOME_METRICS]
    mixed = summary_table({"new": {"n": 3, **dict.fromkeys(SUMMARY_KEYS, 0.5)}, "old": scores["predictions"]})
    assert mixed.loc["expected_exact", "new"] == 50.0 and math.isnan(mixed.loc["expected_exact", "old"])
    assert evaluation_inputs(data, pd.read_parquet(data / "pushes.parquet"))["outcomes"] is None
    assert evaluation_inputs(data, pd.DataFrame({"push_id": ["t0"]})) == {"outcomes": None, "subsets": None}
