"""The budget script (``speed/bench_budget.py``): it times a real ``forscene-bench run`` in a fresh runs folder,
reads back what the run recorded, and judges the wall time against the budget (exit status 1 over it)."""

from __future__ import annotations

import json

import pytest

from conftest import load_script

@pytest.fixture(scope="module")
def bench():
    return load_script("speed/bench_budget.py")


def test_a_run_over_the_budget_is_flagged_and_fails(bench, tiny_dataset, capsys):
    rc = bench.main(["--models", "most_frequent", "--data", str(tiny_dataset), "--budget-s", "0.01",
                     "--threads", "1", "--no-reference"])
    out = capsys.readouterr().out
    summary = json.loads(out.strip().splitlines()[-1])
    assert rc == 1 and summary["within_budget"] is False and " NO " in out
    (row,) = summary["runs"]
    assert row["model"] == "most_frequent" and row["warmup_s"] == 0.0  # a rule has no warm-up
    assert row["wall_s"] > 0.01 and row["rest_s"] == row["wall_s"]
    assert 0.0 <= row["test_exact"] <= 100.0 and len(row["run_id"]) == 32


def test_the_budget_counts_the_whole_wall_time(bench):
    rows = [{"wall_s": 599.0, "warmup_s": 150.0}, {"wall_s": 601.0, "warmup_s": 150.0}]
    assert bench.within_budget(rows[:1], 600) and not bench.within_budget(rows, 600)
    assert bench.within_budget(rows, 601.0)


def test_a_missing_dataset_is_named(bench, tmp_path, capsys):
    assert bench.main(["--data", str(tmp_path / "nowhere"), "--no-reference"]) == 2
    assert str(tmp_path / "nowhere") in capsys.readouterr().err
