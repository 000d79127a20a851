"""Refused before the run exists. A dataset with an empty split: `run`, `sweep` and `evaluate` refuse it in one
line, exit 2, before any MLflow run or run folder exists (the split rule is benchmark.inputs.config.split_tables,
applied once, before the run);
a push table edited to hold a label that is no class (read with --no-verify) and a --pretrained file that is no
state dict are refused the same way."""

from __future__ import annotations

import shutil

import pandas as pd
import pytest

from benchmark import cli
from benchmark.data.format import load_pushes
from conftest import tiny_sets

SETS = sum((["--set", s] for s in tiny_sets()), [])


@pytest.fixture(scope="module")
def no_test_split(tiny_dataset, tmp_path_factory):
    """The tiny dataset with its test pushes removed from the push table (read with --no-verify: it is edited)."""
    copy = tmp_path_factory.mktemp("empty") / "no-test"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    table = load_pushes(copy)
    assert (table["split"] == "test").any()
    table[table["split"] != "test"].to_parquet(copy / "pushes.parquet", index=False)
    return copy


def _runs_in(db) -> int:
    """Runs recorded in the SQLite store ``db`` (0 when the store was never created)."""
    if not db.exists():
        return 0
    import sqlite3

    with sqlite3.connect(db) as con:
        try:
            return con.execute("select count(*) from runs").fetchone()[0]
        except sqlite3.OperationalError:  # no runs table: nothing was created
            return 0


@pytest.mark.parametrize("model", ["force_direction", "alexnet"])
def test_run_refuses_an_empty_test_split(capsys, in_tmp, no_test_split, model):
    sets = SETS if model == "alexnet" else []  # the tiny network sizes; a rule takes no model_kwargs
    rc = cli.main(["run", "--model", model, "--data", str(no_test_split), "--no-verify", *sets])
    _, err = capsys.readouterr()
    assert rc == 2
    assert len(err.strip().splitlines()) == 1, err
    assert "the test split has no pushes" in err and str(no_test_split) in err
    assert _runs_in(in_tmp / "runs" / "mlflow.db") == 0
    assert not [p for p in (in_tmp / "runs").glob("*") if p.is_dir() and p.name != "mlartifacts"]


def test_run_names_the_empty_validation_split_of_a_network(capsys, in_tmp, tiny_dataset, tmp_path):
    copy = tmp_path / "no-val"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    table = load_pushes(copy)
    table[table["split"] != "val"].to_parquet(copy / "pushes.parquet", index=False)
    rc = cli.main(["run", "--model", "alexnet", "--data", str(copy), "--no-verify", *SETS])
    err = capsys.readouterr().err
    assert rc == 2 and "the val split has no pushes" in err and len(err.strip().splitlines()) == 1
    assert _runs_in(in_tmp / "runs" / "mlflow.db") == 0
    # a rule does not validate: the same dataset runs
    assert cli.main(["run", "--model", "force_direction", "--data", str(copy), "--no-verify"]) == 0
    assert _runs_in(in_tmp / "runs" / "mlflow.db") == 1


def test_sweep_refuses_an_empty_test_split(capsys, in_tmp, no_test_split):
    rc = cli.main(["sweep", "--data", str(no_test_split), "grid", "--models", "force_direction", "--seeds", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "the test split has no pushes" in err and len(err.strip().splitlines()) == 1
    assert _runs_in(in_tmp / "runs" / "mlflow.db") == 0


def test_evaluate_refuses_an_empty_test_split(capsys, tmp_path, no_test_split):
    preds = tmp_path / "preds.csv"
    pd.DataFrame({"push_id": ["x"], **{f"pred_{t}": [17] for t in range(6)}}).to_csv(preds, index=False)
    rc = cli.main(["evaluate", "--data", str(no_test_split), "--predictions", str(preds), "--no-verify"])
    err = capsys.readouterr().err
    assert rc == 2 and "the test split has no pushes" in err and len(err.strip().splitlines()) == 1


def test_run_refuses_a_label_that_is_no_class(capsys, in_tmp, tiny_dataset, tmp_path):
    copy = tmp_path / "label99"
    shutil.copytree(tiny_dataset, copy, ignore=shutil.ignore_patterns("cache"))
    table = load_pushes(copy)
    victim = table["push_id"].iloc[3]
    table.loc[3, "label_0"] = 99
    table.to_parquet(copy / "pushes.parquet", index=False)
    rc = cli.main(["run", "--model", "force_direction", "--data", str(copy), "--no-verify"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "label_0" in err and repr(victim) in err and "99" in err
    assert _runs_in(in_tmp / "runs" / "mlflow.db") == 0


def test_run_refuses_a_pretrained_file_that_is_no_state_dict(capsys, in_tmp, tiny_dataset):
    junk = in_tmp / "weights.pth"
    junk.write_text("not a state dict\n")
    rc = cli.main(["run", "--model", "alexnet", "--data", str(tiny_dataset), "--pretrained", str(junk), *SETS])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "could not read a state dict from" in err and str(junk) in err
    assert _runs_in(in_tmp / "runs" / "mlflow.db") == 0
