"""The per-subset table a run prints at its end: exact on every push, the scene-decided ones and each event."""

from __future__ import annotations

import numpy as np
import pytest

from benchmark.eval.metrics import evaluate
from benchmark.eval.predictions import subset_table

STOP = 17


def seq(*steps):
    return list(steps) + [STOP] * (6 - len(steps))


def test_subset_table_counts_and_scores_each_subset_by_hand():
    truth = np.array([seq(0), seq(1), seq(2, 2), seq(), seq(3)])
    model = np.array([seq(0), seq(5), seq(2, 2), seq(), seq(4)])  # right on pushes 0, 2, 3
    floor = np.array([seq(0), seq(1), seq(2), seq(), seq(4)])  # right on pushes 0, 1, 3
    wall = np.array([False, True, True, False, True])
    fell = np.array([True, False, False, False, False])
    subsets = {"scene_decided": wall | fell, "free": ~(wall | fell), "event/touched_wall": wall, "event/fell": fell}
    scores = {"model": evaluate(truth, model, subsets=subsets), "floor": evaluate(truth, floor, subsets=subsets)}
    t = subset_table(scores)
    assert list(t.index) == ["all", "scene_decided", "free", "event/touched_wall", "event/fell"]
    assert t.loc["all", "n"] == 5 and t.loc["event/touched_wall", "n"] == 3 and t.loc["event/fell", "n"] == 1
    assert t.loc["all", "model"] == pytest.approx(60.0) and t.loc["all", "floor"] == pytest.approx(60.0)
    assert t.loc["event/touched_wall", "model"] == pytest.approx(33.33) == t.loc["event/touched_wall", "floor"]
    assert t.loc["scene_decided", "model"] == pytest.approx(50.0)  # pushes 0, 1, 2, 4: right on 0 and 2
    assert t.loc["free", "floor"] == pytest.approx(100.0)  # push 3 only


def test_subset_table_is_empty_without_subsets():
    truth = np.array([seq(0), seq(1)])
    assert subset_table({"m": evaluate(truth, truth)}).empty
