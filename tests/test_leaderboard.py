"""The leaderboard from a real SQLite MLflow store: one table per dataset (never mixed), the paired test against the
best row on a hand-computed case, the held-out table, the outputs and their MLflow artifact, --check, and the
submission path."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from scipy.stats import binom

from benchmark import cli
from benchmark.data.format import load_manifest, load_pushes
from conftest import TINY_SEED, few_outcomes

STOP = 17
LABELS = [f"label_{t}" for t in range(6)]
PREDS = [f"pred_{t}" for t in range(6)]
REPO = Path(__file__).resolve().parent.parent


def terminated(a: np.ndarray) -> np.ndarray:
    """Everything after the first stop becomes stop (written out here, not the suite's helper)."""
    a = np.array(a, dtype=np.int64)
    for row in a:
        hit = np.flatnonzero(row == STOP)
        if hit.size:
            row[hit[0]:] = STOP
    return a


def run_cli(args: list[str]) -> tuple[int, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(args)
    return rc, out.getvalue()


def most_frequent_exact(data: Path) -> float:
    """The most_frequent rule's exact accuracy worked out from the push table alone (ties: smallest sequence)."""
    table = load_pushes(data)
    train = [tuple(r) for r in terminated(table[table["split"] == "train"][LABELS].to_numpy())]
    counts = pd.Series(train).value_counts()
    best = min(s for s in counts.index if counts[s] == counts.max())
    test = terminated(table[table["split"] == "test"][LABELS].to_numpy())
    return float((test == np.array(best)).all(axis=1).mean())


@pytest.fixture(scope="module")
def other_dataset(tmp_path_factory):
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.sources import ProceduralSource

    out = tmp_path_factory.mktemp("data_b") / "forscene-tiny-b"
    build_dataset(ProceduralSource(scenes=4), out, BuildConfig(seed=TINY_SEED, outcomes=few_outcomes()), workers=1,
                  progress=False)
    return out


@pytest.fixture(scope="module")
def board(tiny_dataset, other_dataset, tmp_path_factory) -> dict:
    """A store with rule runs on two datasets, a held-out sweep, two submissions, and its leaderboard."""
    root = tmp_path_factory.mktemp("board")
    uri = "sqlite:///" + str(root / "mlflow.db")
    runs = str(root / "runs")
    common = ["--tracking-uri", uri, "--runs-dir", runs, "--no-progress"]
    rc, _ = run_cli(["sweep", "--models", "most_frequent", "--seeds", "0,1", "--data", str(tiny_dataset), *common])
    assert rc == 0
    rc, _ = run_cli(["sweep", "held-out", "--model", "force_direction", "--categories", "chair", "--seeds", "0",
                     "--data", str(tiny_dataset), *common])
    assert rc == 0
    rc, _ = run_cli(["sweep", "--models", "most_frequent", "--seeds", "0", "--data", str(other_dataset), *common])
    assert rc == 0

    table = load_pushes(tiny_dataset)
    test = table[table["split"] == "test"].reset_index(drop=True)
    perfect = pd.DataFrame({"push_id": test["push_id"], **{p: test[lab] for p, lab in zip(PREDS, LABELS)}})
    one_wrong = perfect.copy()
    one_wrong.loc[0, PREDS] = [3 if test.loc[0, "label_0"] != 3 else 4, STOP, STOP, STOP, STOP, STOP]
    perfect.to_csv(root / "perfect.csv", index=False)
    one_wrong.to_csv(root / "one_wrong.csv", index=False)
    (root / "meta.yaml").write_text("method: the truth, read from the push table\nexternal_data: none\n"
                                    "tuned_on: val\nparameters: 0\n")
    submit = ["submit", "--data", str(tiny_dataset), "--tracking-uri", uri, "--runs-dir", runs, "--no-verify"]
    rc, perfect_out = run_cli([*submit, "--predictions", str(root / "perfect.csv"), "--name", "perfect",
                               "--meta", str(root / "meta.yaml")])
    assert rc == 0
    rc, _ = run_cli([*submit, "--predictions", str(root / "one_wrong.csv"), "--name", "one_wrong"])
    assert rc == 0
    rc, out = run_cli(["leaderboard", "--tracking-uri", uri, "--runs-dir", runs, "--out", str(root / "lb")])
    assert rc == 0, out
    return {"uri": uri, "runs": runs, "root": root, "out": root / "lb", "stdout": out, "perfect_out": perfect_out,
            "submit": submit, "n_test": len(test), "test": test}


def zoo(board) -> pd.DataFrame:
    return pd.read_csv(board["out"] / "leaderboard.csv")


def test_one_table_per_dataset_never_mixed(board, tiny_dataset, other_dataset):
    df = zoo(board)
    tiny, other = load_manifest(tiny_dataset)["dataset_id"], load_manifest(other_dataset)["dataset_id"]
    assert set(df["dataset_id"]) == {tiny, other}
    mf = df[df["method"] == "most_frequent"].set_index("dataset_id")
    assert mf.loc[tiny, "runs"] == 2 and mf.loc[other, "runs"] == 1
    assert mf.loc[tiny, "exact_mean"] == pytest.approx(100 * most_frequent_exact(tiny_dataset), abs=1e-3)
    assert mf.loc[other, "exact_mean"] == pytest.approx(100 * most_frequent_exact(other_dataset), abs=1e-3)
    assert most_frequent_exact(tiny_dataset) != most_frequent_exact(other_dataset)  # a mix would show
    assert set(df[df["dataset_id"] == other]["method"]) == {"most_frequent"}
    md = (board["out"] / "leaderboard.md").read_text()
    assert md.count("## Dataset `") == 2


def test_paired_bootstrap_on_hand_computed_cases():
    from benchmark.eval.significance import paired_bootstrap

    rng = np.random.default_rng(0)
    same = paired_bootstrap(np.array([1, 0, 1, 0.]), np.array([1, 0, 1, 0.]), rng, 500)
    assert same["p"] == 1.0 and same["delta"] == 0.0
    always = paired_bootstrap(np.zeros(5), np.ones(5), rng, 999)  # b better on every push: never crosses 0
    assert always["p"] == pytest.approx(1 / 1000) and always["delta"] == 1.0
    # d = (1, 0, 0, 0): delta* = X / 4 with X ~ Binomial(4, 1/4); |delta* - 1/4| >= 1/4 iff X = 0 or X >= 2
    expected = 0.75 ** 4 + (1 - 0.75 ** 4 - 4 * 0.25 * 0.75 ** 3)  # 0.578
    one = paired_bootstrap(np.zeros(4), np.array([1, 0, 0, 0.]), rng, 20000)
    assert one["p"] == pytest.approx(expected, abs=0.015) and one["delta"] == 0.25


def test_each_row_is_tested_against_the_best_on_the_same_pushes(board, tiny_dataset):
    df = zoo(board)
    df = df[df["dataset_id"] == load_manifest(tiny_dataset)["dataset_id"]].set_index("method")
    n = board["n_test"]
    assert df.loc["perfect (submission)", "best"] and df.loc["perfect (submission)", "exact_mean"] == 100.0
    row = df.loc["one_wrong (submission)"]
    assert row["exact_mean"] == pytest.approx(100 * (n - 1) / n, abs=1e-3)
    assert row["delta_exact_to_best"] == pytest.approx(-100 / n, abs=1e-3)
    # one discordant push among n: X ~ Binomial(n, 1/n) resampled copies of it; p = P(X = 0) + P(X >= 2)
    assert row["p_vs_best"] == pytest.approx(binom.pmf(0, n, 1 / n) + binom.sf(1, n, 1 / n), abs=0.02)
    assert df.loc["most_frequent", "p_vs_best"] < 0.05  # far below a perfect row


def test_held_out_table_in_the_papers_layout(board, tiny_dataset):
    held = pd.read_csv(board["out"] / "held_out.csv")
    held = held[held["method"] == "force_direction"].set_index("held_out")
    assert list(held.index) == ["chair", "average", "all categories seen"]
    test = board["test"]
    assert held.loc["chair", "n_test_held_out"] == (test["category"] == "chair").sum()
    runs = MlflowClient(board["uri"]).search_runs(
        [MlflowClient(board["uri"]).get_experiment_by_name("forscene-bench").experiment_id],
        filter_string="tags.`forscene.model` = 'force_direction' and params.held_out = 'None'")
    (seen,) = runs
    preds = pd.read_parquet(Path(board["runs"]) / seen.info.run_id / "predictions" / "test_predictions.parquet")
    chair = preds[preds["category"] == "chair"]
    seen_exact = 100 * (terminated(chair[PREDS].to_numpy()) == terminated(chair[LABELS].to_numpy())).all(1).mean()
    assert held.loc["chair", "seen_exact_mean"] == pytest.approx(seen_exact, abs=1e-3)
    assert held.loc["chair", "drop_mean"] == pytest.approx(seen_exact - held.loc["chair", "held_out_exact_mean"], abs=1e-3)
    assert held.loc["all categories seen", "full_exact_mean"] == pytest.approx(100 * seen.data.metrics["test/exact"])


def test_outputs_written_and_logged_as_an_mlflow_artifact(board):
    out = board["out"]
    for name in ("leaderboard.md", "leaderboard.csv", "held_out.csv", "leaderboard.html"):
        assert (out / name).stat().st_size > 0
    plots = sorted((out / "plots").glob("*.png"))
    assert len(plots) == 2 * 2 + 1  # bars and relaxed curves per dataset, one held-out plot
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in plots)
    html = (out / "leaderboard.html").read_text()
    assert html.count("<img ") == len(plots) and "<table" in html
    client = MlflowClient(board["uri"])
    (run,) = client.search_runs([client.get_experiment_by_name("forscene-bench-leaderboard").experiment_id])
    logged = {a.path for a in client.list_artifacts(run.info.run_id, "leaderboard")}
    assert {"leaderboard/leaderboard.md", "leaderboard/leaderboard.csv", "leaderboard/plots"} <= logged


def test_paper_numbers_beside_both_readings(board):
    from benchmark.leaderboard import load_reference, paper_numbers

    ref = load_reference()
    assert set(ref["readings"]) == {"exact", "exact_moving"}
    assert paper_numbers(ref, "alexnet", "network") == (16.5, 59.8)  # docs/conventions.md, "Paper reference numbers"
    assert np.isnan(paper_numbers(ref, "alexnet", "submission")[0])
    md = (board["out"] / "leaderboard.md").read_text()
    assert "Reading `exact`:" in md and "Reading `exact_moving`:" in md and "another dataset" in md


def test_check_fails_on_a_regression_and_on_a_missing_row(board, tiny_dataset, tmp_path):
    from benchmark.leaderboard import build, check, collect, load_reference

    measured = 100 * most_frequent_exact(tiny_dataset)
    ds = load_manifest(tiny_dataset)["dataset_id"][:12]
    header = "dataset,method,held_out,metric,expected,tolerance\n"
    good = tmp_path / "good.csv"
    good.write_text(header + f"{ds},most_frequent,,exact,{measured:.2f},0.1\n"
                    f"{ds},force_direction,chair,full_exact,{zoo_full_exact(board):.2f},0.1\n")
    groups = build(collect(board["uri"]), load_reference(), n_boot=100)
    assert check(groups, good) == []
    bad = tmp_path / "bad.csv"
    bad.write_text(header + f"{ds},most_frequent,,exact,{measured + 5:.2f},1\n{ds},alexnet · quick,,exact,20,1\n")
    rc, out = run_cli(["leaderboard", "--tracking-uri", board["uri"], "--out", str(tmp_path / "lb"), "--no-log",
                       "--check", str(bad)])
    assert rc == 1
    assert "regression" in out and "alexnet · quick exact" in out and "missing from the leaderboard" in out


def zoo_full_exact(board) -> float:
    held = pd.read_csv(board["out"] / "held_out.csv")
    return float(held[(held["method"] == "force_direction") & (held["held_out"] == "chair")]["full_exact_mean"].iloc[0])


def test_submission_is_scored_recorded_and_listed(board, tiny_dataset):
    client = MlflowClient(board["uri"])
    run_id = board["perfect_out"].split("recorded as MLflow run ")[1].split()[0]
    run = client.get_run(run_id)
    tags = run.data.tags
    assert tags["forscene.submission"] == "true" and tags["forscene.model"] == "perfect"
    assert tags["dataset.checksum"] == load_manifest(tiny_dataset)["checksum"]
    assert tags["meta.external_data"] == "none" and tags["meta.tuned_on"] == "val"
    assert len(tags["submission.file_sha256"]) == 64
    assert run.data.metrics["test/exact"] == 1.0 and run.data.params["n_test"] == str(board["n_test"])
    assert {a.path for a in client.list_artifacts(run_id, "predictions")} == {"predictions/test_predictions.parquet"}
    assert "lacks" in board["perfect_out"] and "authors" in board["perfect_out"]  # recommended meta keys named

    again = board["submit"] + ["--predictions", str(board["root"] / "perfect.csv"), "--name", "perfect"]
    rc, out = run_cli(again)
    assert rc == 0 and f"already recorded (same name, seed, dataset and file): MLflow run {run_id}" in out
    assert len(client.search_runs([run.info.experiment_id], "tags.`forscene.model` = 'perfect'")) == 1

    df = zoo(board)
    row = df[df["method"] == "perfect (submission)"].iloc[0]
    assert row["kind"] == "submission" and row["runs"] == 1


def test_a_bad_submission_is_refused_with_one_line(board, tmp_path, capsys):
    rc = cli.main([*board["submit"], "--predictions", str(board["root"] / "perfect.csv"), "--name", "alexnet"])
    assert rc == 2 and "registered model" in capsys.readouterr().err
    short = pd.read_csv(board["root"] / "perfect.csv").iloc[1:]
    short.to_csv(tmp_path / "short.csv", index=False)
    rc = cli.main([*board["submit"], "--predictions", str(tmp_path / "short.csv"), "--name", "short"])
    err = capsys.readouterr().err
    assert rc == 2 and "1 test push ids missing" in err


def test_the_committed_leaderboard_is_generated_from_the_committed_records(tmp_path, monkeypatch):
    """leaderboards/default/ and the README's headline table are what `leaderboard --records leaderboards/results` writes today: a record added,
    removed or edited without regenerating the tables (or a change to how the tables are made) fails here. Whether
    the records themselves re-score against a freshly built dataset is CI's check (.ci/run)."""
    monkeypatch.chdir(REPO)  # the page names the records folder as given: leaderboards/results
    readme = tmp_path / "README.md"
    readme.write_text((REPO / "README.md").read_text())
    rc, out = run_cli(["leaderboard", "--records", "leaderboards/results", "--out", str(tmp_path), "--readme",
                       str(readme)])
    assert rc == 0, out
    assert readme.read_text() == (REPO / "README.md").read_text()  # the README's table is the records' own
    committed = REPO / "leaderboards" / "default"
    assert (tmp_path / "headline.md").read_text() == (committed / "headline.md").read_text()
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "leaderboard.csv"), pd.read_csv(committed / "leaderboard.csv"))
    assert (tmp_path / "leaderboard.md").read_text() == (committed / "leaderboard.md").read_text()
    assert (tmp_path / "events.md").read_text() == (committed / "events.md").read_text()
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == sorted(p.name for p in (committed / "plots").iterdir())


def test_nearest_neighbour_seeds_are_one_method_whatever_feature_run_they_read():
    """Each seed's nearest neighbour reads its own seed's CNN-RNN, so the feature run is not part of the method;
    another model_kwargs value still is."""
    from benchmark.leaderboard import method_of

    def key(**kwargs):
        params = {"model": "nearest_neighbour_resnet", "seed": "0", "train_splits": "['train']",
                  **{f"model_kwargs.{k}": v for k, v in kwargs.items()}}
        return method_of("nearest_neighbour_resnet", "quick", params, "baseline")

    seed0 = key(features_from="runs/aaa/checkpoints/best.ckpt", features_run="aaa")
    seed1 = key(features_from="runs/bbb/checkpoints/best.ckpt", features_run="bbb")
    assert seed0 == seed1 and seed0[1] == "nearest_neighbour_resnet"
    assert key(features_run="aaa", k="3")[0] != seed0[0]


def test_floor_margins_on_hand_computed_cases():
    """Issue 8's bar: mean - floor > std over seeds, the newest run per seed, no verdict from one run."""
    from benchmark.leaderboard import Record, floor_margins

    def rec(model, seed, exact, kind="network", start=1):
        return Record(run_id=f"{model}-{seed}-{start}", model=model, seed=str(seed), dataset_id="c", format_version="3",
                      source="procedural", kind=kind, key=(model,), label=model, held_out=None,
                      metrics={"exact": exact}, held_metrics={}, params={}, start_time=start, artifact_uri="")

    records = [rec("force_direction", s, 0.35, kind="floor") for s in (0, 1, 2)]
    records += [rec("a", 0, 0.10, start=0), rec("a", 0, 0.38), rec("a", 1, 0.40), rec("a", 2, 0.39)]  # 39 +- 1
    records += [rec("b", 2, 0.38), rec("b", 0, 0.36), rec("b", 1, 0.34)]  # 36 +- 2
    records += [rec("c", 0, 0.50)]
    df = floor_margins(records).set_index("method")
    assert df.loc["a", "exact_by_seed"] == pytest.approx([38.0, 40.0, 39.0])  # the older seed-0 run is not read
    assert (df.loc["a", "exact_mean"], df.loc["a", "exact_std"], df.loc["a", "margin"]) == pytest.approx((39.0, 1.0, 4.0))
    assert bool(df.loc["a", "clears"])
    assert df.loc["b", "exact_by_seed"] == pytest.approx([36.0, 34.0, 38.0])  # in seed order
    assert (df.loc["b", "exact_std"], df.loc["b", "margin"]) == pytest.approx((2.0, 1.0)) and not df.loc["b", "clears"]
    assert df.loc["c", "margin"] == pytest.approx(15.0) and not df.loc["c", "clears"]  # one run: no spread to beat
    assert list(df.index) == ["c", "a", "b"] and "force_direction" not in df.index
    assert floor_margins(records, floor="most_frequent").empty


@pytest.mark.parametrize("body, names", [
    ("", ["no expected numbers"]),
    ("3bf7692f6666,force_lookup,,exact,nan,0.5\n", ["line 2", "finite"]),
    ("3bf7692f6666,force_lookup,,exact,41.3,-1\n", ["line 2", ">= 0"]),
    (",force_lookup,,exact,41.3,0.5\n", ["line 2", "'dataset' is empty"]),
])
def test_an_expected_numbers_file_that_checks_nothing_is_refused(tmp_path, body, names):
    from benchmark.errors import UserError
    from benchmark.leaderboard import read_expected

    path = tmp_path / "expected.csv"
    path.write_text("dataset,method,held_out,metric,expected,tolerance\n" + body)
    with pytest.raises(UserError) as e:
        read_expected(path)
    assert all(n in str(e.value) for n in names), str(e.value)


def test_check_is_read_before_any_output_is_written(tmp_path):
    (tmp_path / "expected.csv").write_text("dataset,method,held_out,metric,expected,tolerance\n")
    out = tmp_path / "lb"
    rc, _ = run_cli(["leaderboard", "--records", str(REPO / "leaderboards" / "results"), "--out", str(out),
                     "--check", str(tmp_path / "expected.csv")])
    assert rc == 2 and not out.exists()


def test_the_events_table_gives_each_subset_per_method_mean_and_std(tmp_path):
    """Records with known per-event metrics: one row per main-table row (floor and ceiling included, in its order),
    exact per subset as mean ± std over seeds, the subset's test pushes in the heading; written as events.md /
    .csv and as a section of leaderboard.md and the page."""
    from benchmark.leaderboard import Record, build, write_outputs

    def rec(model, kind, seed, exact, events):
        path = tmp_path / f"{model}-{seed}.parquet"
        df = pd.DataFrame({"push_id": [f"p{i}" for i in range(10)], "category": "chair"})
        for t in range(6):
            df[f"label_{t}"] = STOP
            df[f"pred_{t}"] = [STOP if i < 10 * exact else 3 for i in range(10)] if t == 0 else STOP
        df.to_parquet(path, index=False)
        metrics = {"exact": exact, "n": 10}
        for subset, (n, value) in events.items():
            metrics[f"{subset}/n"], metrics[f"{subset}/exact"] = n, value
        return Record(run_id=f"{model}-{seed}", model=model, seed=str(seed), dataset_id="e" * 64,
                      format_version="forscene-dataset/3", source="procedural", kind=kind, key=("rule", model),
                      label=model, held_out=None, metrics=metrics, held_metrics={}, params={}, start_time=1,
                      artifact_uri="", predictions=str(path), protocol="rule")

    records = [rec("a_floor", "floor", 0, 0.4, {"event/fell": (3, 0.0), "event/touched_wall": (4, 0.25)}),
               rec("b_ceiling", "ceiling", 0, 0.9, {"event/fell": (3, 2 / 3), "event/touched_wall": (4, 1.0)}),
               rec("c_method", "baseline", 0, 0.6, {"event/fell": (3, 1 / 3), "event/touched_wall": (4, 0.5)}),
               rec("c_method", "baseline", 1, 0.5, {"event/fell": (3, 0.0), "event/touched_wall": (4, 0.75)})]
    [g] = build(records, {}, n_boot=100)
    assert list(g.events["method"]) == list(g.zoo["method"]) == ["b_ceiling", "c_method", "a_floor"]
    ev = g.events.set_index("method")
    assert {c.split("/exact")[0] for c in ev.columns if "/exact" in c} == {"event/fell", "event/touched_wall"}
    assert ev.loc["c_method", "event/fell/exact_mean"] == pytest.approx(100 / 6)
    assert ev.loc["c_method", "event/fell/exact_std"] == pytest.approx(np.std([100 / 3, 0.0], ddof=1))
    assert ev.loc["c_method", "event/touched_wall/exact_mean"] == pytest.approx(62.5)
    assert ev.loc["a_floor", "event/touched_wall/n"] == 4 and ev.loc["c_method", "runs"] == 2

    write_outputs([g], tmp_path / "lb", {}, "sqlite:///x.db")
    md = (tmp_path / "lb" / "events.md").read_text()
    assert "| method | kind | runs | touched a wall (n=4) | fell (n=3) |" in md
    assert "| `b_ceiling` | ceiling | 1 | 100.0 | 66.7 |" in md
    assert "| `c_method` | baseline | 2 | 62.5 ± 17.7 | 16.7 ± 23.6 |" in md
    assert "| `a_floor` | floor | 1 | 25.0 | 0.0 |" in md
    csv = pd.read_csv(tmp_path / "lb" / "events.csv").set_index("method")
    assert csv.loc["c_method", "event/fell/exact_mean"] == pytest.approx(100 / 6, abs=1e-4)
    assert csv.loc["a_floor", "dataset_id"] == "e" * 64
    assert "### Per event" in (tmp_path / "lb" / "leaderboard.md").read_text()
    assert "<h3>Per event</h3>" in (tmp_path / "lb" / "leaderboard.html").read_text()
