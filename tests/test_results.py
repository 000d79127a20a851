"""Committed results records: exported from a store, read back as the leaderboard's records, re-scored against
the dataset; an edited prediction or metric fails naming its record."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

from benchmark import cli
from benchmark.data.format import load_manifest, load_pushes


def run_cli(args: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main([str(a) for a in args])
    return rc, out.getvalue()


@pytest.fixture(scope="module")
def exported(tiny_dataset, tmp_path_factory) -> dict:
    """Rule runs (two seeds of most_frequent, force_lookup, chance) in a store, exported as records."""
    root = tmp_path_factory.mktemp("results")
    uri = "sqlite:///" + str(root / "mlflow.db")
    common = ["--tracking-uri", uri, "--runs-dir", root / "runs", "--no-progress"]
    rc, out = run_cli(["sweep", "--models", "most_frequent,force_lookup,chance", "--seeds", "0,1", "--data",
                       tiny_dataset, *common])
    assert rc == 0, out
    records = root / "records"
    rc, out = run_cli(["leaderboard", "--tracking-uri", uri, "--runs-dir", root / "runs", "--out", root / "lb",
                       "--data", tiny_dataset, "--export-records", records, "--no-log"])
    assert rc == 0, out
    return {"root": root, "records": records, "uri": uri}


def _copy(exported, tmp_path) -> Path:
    dst = tmp_path / "records"
    shutil.copytree(exported["records"], dst)
    return dst


def test_the_layout_is_dataset_method_seed(exported, tiny_dataset):
    identity = load_manifest(tiny_dataset)["dataset_id"]
    files = sorted(p.relative_to(exported["records"]).as_posix() for p in exported["records"].rglob("*.*"))
    assert f"{identity[:12]}/most_frequent/seed0.json" in files
    assert f"{identity[:12]}/most_frequent/seed1.parquet" in files
    assert len(files) == 12  # 3 rules x 2 seeds x (record, predictions)
    record = json.loads((exported["records"] / identity[:12] / "force_lookup" / "seed0.json").read_text())
    assert record["format"] == "forscene-result/1" and record["dataset_id"] == identity
    assert record["config"]["model"] == "force_lookup" and record["seed"] == "0"
    assert {"package.version", "git.commit"} <= set(record["tags"]) and record["wall_s"] > 0
    test = load_pushes(tiny_dataset).query("split == 'test'")
    assert 0 <= record["metrics"]["exact"] <= 1 and record["metrics"]["n"] == len(test)


def test_the_leaderboard_from_records_equals_the_one_from_the_store(exported, tmp_path):
    rc, _ = run_cli(["leaderboard", "--tracking-uri", exported["uri"], "--runs-dir", exported["root"] / "runs",
                     "--out", tmp_path / "store", "--no-log"])
    assert rc == 0
    rc, _ = run_cli(["leaderboard", "--records", exported["records"], "--out", tmp_path / "files"])
    assert rc == 0
    a, b = (pd.read_csv(tmp_path / d / "leaderboard.csv") for d in ("store", "files"))
    pd.testing.assert_frame_equal(a, b)


def test_rescore_and_rerun_pass_on_untouched_records(exported, tiny_dataset, tmp_path):
    rc, out = run_cli(["leaderboard", "--records", exported["records"], "--out", tmp_path / "lb", "--rescore",
                       tiny_dataset, "--rerun-rules"])
    assert rc == 0, out
    assert "rescore: 6 records of dataset" in out and "all re-scored metrics equal the recorded ones" in out


def test_an_edited_prediction_fails_naming_its_record(exported, tiny_dataset, tmp_path):
    records = _copy(exported, tmp_path)
    identity = load_manifest(tiny_dataset)["dataset_id"][:12]
    path = records / identity / "force_lookup" / "seed1.parquet"
    preds = pd.read_parquet(path)
    truth = preds.loc[0, "label_0"]
    preds.loc[0, [f"pred_{t}" for t in range(6)]] = [3 if truth != 3 else 4, 17, 17, 17, 17, 17]
    preds.loc[0, [f"label_{t}" for t in range(6)]] = preds.loc[0, [f"pred_{t}" for t in range(6)]].to_numpy()
    preds.to_parquet(path, index=False)  # the file's own labels edited too: the check reads the dataset's
    rc, out = run_cli(["leaderboard", "--records", records, "--out", tmp_path / "lb", "--rescore", tiny_dataset])
    assert rc == 1
    failed = [line for line in out.splitlines() if line.startswith("RESCORE FAILED")]
    assert failed and all(f"{identity}/force_lookup/seed1.json" in line for line in failed)
    assert any("test/exact recorded" in line for line in failed)


def test_an_edited_metric_fails_and_a_refit_rule_must_predict_the_same(exported, tiny_dataset, tmp_path):
    records = _copy(exported, tmp_path)
    identity = load_manifest(tiny_dataset)["dataset_id"][:12]
    path = records / identity / "most_frequent" / "seed0.json"
    record = json.loads(path.read_text())
    record["metrics"]["exact"] += 0.01
    path.write_text(json.dumps(record))
    rc, out = run_cli(["leaderboard", "--records", records, "--out", tmp_path / "lb", "--rescore", tiny_dataset])
    assert rc == 1 and f"RESCORE FAILED: {path}: test/exact recorded" in out
    # predictions and metrics consistent with each other, but not what the rule predicts: the re-fit catches it
    records = _copy(exported, tmp_path / "b")
    chance = records / identity / "chance" / "seed0.parquet"
    shutil.copy(records / identity / "chance" / "seed1.parquet", chance)
    record_path = records / identity / "chance" / "seed0.json"
    record = json.loads(record_path.read_text())
    record["metrics"] = json.loads((records / identity / "chance" / "seed1.json").read_text())["metrics"]
    record_path.write_text(json.dumps(record))
    rc, out = run_cli(["leaderboard", "--records", records, "--out", tmp_path / "lb2", "--rescore", tiny_dataset])
    assert rc == 0, out
    rc, out = run_cli(["leaderboard", "--records", records, "--out", tmp_path / "lb3", "--rescore", tiny_dataset,
                       "--rerun-rules"])
    assert rc == 1 and f"{identity}/chance/seed0.json: re-fitted chance predicts" in out


def test_a_dataset_without_records_fails(exported, tmp_path):
    from benchmark.data.build import BuildConfig, OutcomeConfig, build_dataset
    from benchmark.sources import ProceduralSource

    other = tmp_path / "other"
    build_dataset(ProceduralSource(scenes=3), other, BuildConfig(seed=5, outcomes=OutcomeConfig(samples=1)),
                  workers=1, progress=False)
    rc, out = run_cli(["leaderboard", "--records", exported["records"], "--out", tmp_path / "lb", "--rescore", other])
    assert rc == 1 and "has no committed record" in out and "does not reproduce the reference dataset" in out


def test_a_stores_runs_sit_beside_the_committed_rows(exported, tmp_path):
    """`leaderboard --with-records`: a user's re-run lands in the committed table as a row of its own."""
    out = tmp_path / "lb"
    rc, text = run_cli(["leaderboard", "--with-records", exported["records"], "--tracking-uri", exported["uri"],
                        "--runs-dir", exported["root"] / "runs", "--out", out, "--no-log"])
    assert rc == 0, text
    table = pd.read_csv(out / "leaderboard.csv")
    assert len(set(table["dataset_id"])) == 1  # one dataset, one table
    methods = set(table["method"])
    assert {"force_lookup", "force_lookup (this store)", "most_frequent", "most_frequent (this store)"} <= methods
    rows = table.set_index("method")
    # the same rule, the same seeds, the same pushes: the re-run equals the committed row
    assert rows.loc["force_lookup (this store)", "exact_mean"] == pytest.approx(rows.loc["force_lookup", "exact_mean"])
    rc, text = run_cli(["leaderboard", "--with-records", exported["records"], "--records", exported["records"],
                        "--out", out])
    assert rc == 2
