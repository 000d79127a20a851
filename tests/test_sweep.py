"""Sweeps: the exact-category held-out filter (data module and rule path), held-out and grid sweeps into a real
SQLite MLflow store, skipping finished runs (same config and dataset ID), resuming a killed one."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient

from benchmark import cli
from benchmark.data.format import load_manifest, load_pushes
from benchmark.errors import ConfigError
from benchmark.inputs.config import InputConfig, seen_pushes
from benchmark.sweep import run_one, run_sweep
from benchmark.train.config import RunConfig, resolve_config
from conftest import TINY_SEED, TINY_SIZE, few_outcomes

STOP = 17


def terminated(a: np.ndarray) -> np.ndarray:
    """Everything after the first stop becomes stop (written out here, not the suite's helper)."""
    a = a.copy()
    for row in a:
        hit = np.flatnonzero(row == STOP)
        if hit.size:
            row[hit[0]:] = STOP
    return a


def runs_of(uri: str) -> list:
    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("forscene-bench")
    return client.search_runs([exp.experiment_id], max_results=1000)


@pytest.fixture(scope="module")
def empty_store(tmp_path_factory) -> Path:
    """A real SQLite MLflow store with its tables made (once: the migrations take seconds), no runs."""
    db = tmp_path_factory.mktemp("store") / "template.db"
    MlflowClient("sqlite:///" + str(db)).search_experiments()
    return db


@pytest.fixture
def uri(empty_store, tmp_path) -> str:
    """A fresh store for one test: a copy of the empty one."""
    shutil.copy(empty_store, tmp_path / "mlflow.db")
    return "sqlite:///" + str(tmp_path / "mlflow.db")


@pytest.fixture(scope="module")
def other_dataset(tmp_path_factory):
    """A second tiny dataset (4 of the same scenes: another table, another dataset ID)."""
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.sources import ProceduralSource

    out = tmp_path_factory.mktemp("data_b") / "forscene-tiny-b"
    build_dataset(ProceduralSource(scenes=4), out, BuildConfig(seed=TINY_SEED, outcomes=few_outcomes()), workers=1,
                  progress=False)
    return out


# --------------------------------------------------------------------------------- the held-out filter


def test_held_out_drops_exactly_that_category_name():
    table = pd.DataFrame({"category": ["chair", "sofa_chair", "chair", "chairs", "table", "Chair"],
                          "split": ["train"] * 6})
    kept = seen_pushes(table, "chair")
    assert kept["category"].tolist() == ["sofa_chair", "chairs", "table", "Chair"]
    assert seen_pushes(table, None) is table
    with pytest.raises(ConfigError, match="no push of category 'bed'"):
        seen_pushes(table, "bed")


def test_held_out_key_reads_none_and_a_name():
    assert resolve_config("most_frequent", sets=["held_out=chair"]).held_out == "chair"
    assert resolve_config("most_frequent", sets=["held_out=none"]).held_out is None
    assert resolve_config("most_frequent").held_out is None
    assert RunConfig.from_dict({"held_out": "sofa_chair"}).input.held_out == "sofa_chair"


def test_data_module_drops_the_category_from_train_and_val_only(tiny_dataset, monkeypatch):
    """Some pillow pushes relabelled sofa_chair: holding out chair keeps them; test keeps the chairs."""
    import benchmark.inputs.datamodule as datamodule

    table = load_pushes(tiny_dataset)
    relabelled = table.copy()
    relabelled.loc[relabelled["category"] == "pillow", "category"] = "sofa_chair"
    monkeypatch.setattr(datamodule, "load_pushes", lambda path: relabelled)
    chair = relabelled["category"] == "chair"
    assert (chair & (relabelled["split"] == "train")).sum() > 0 and (chair & (relabelled["split"] == "test")).sum() > 0
    dm = datamodule.ForSceneDataModule(tiny_dataset, InputConfig(size=TINY_SIZE, held_out="chair"))
    dm.prepare_data()
    dm.setup("fit")
    train, val, test = (dm.splits[s].table for s in ("train", "val", "test"))
    assert "chair" not in set(train["category"]) and "chair" not in set(val["category"])
    assert len(train) == ((relabelled["split"] == "train") & ~chair).sum()
    assert len(val) == ((relabelled["split"] == "val") & ~chair).sum()
    assert (train["category"] == "sofa_chair").sum() == ((relabelled["split"] == "train")
                                                         & (relabelled["category"] == "sofa_chair")).sum() > 0
    assert len(test) == (relabelled["split"] == "test").sum() and (test["category"] == "chair").sum() == \
        (chair & (relabelled["split"] == "test")).sum()


# ------------------------------------------------------------------------------------- held-out sweep


def test_held_out_sweep_records_each_category_and_the_all_seen_run(tiny_dataset, uri, tmp_path, capsys):
    rc = cli.main(["sweep", "held-out", "--model", "force_direction", "--categories", "chair,sofa_chair,table",
                   "--seeds", "0", "--data", str(tiny_dataset), "--tracking-uri", uri,
                   "--runs-dir", str(tmp_path / "runs"), "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0, out
    table = load_pushes(tiny_dataset)
    assert (table["category"] == "sofa_chair").sum() == 0  # the tiny dataset has none: named and skipped
    assert "category sofa_chair: no push of this category in the dataset" in out
    assert (table[table["split"] == "train"]["category"] == "table").sum() == 0
    assert "category table: no training push" in out

    runs = runs_of(uri)
    parents = [r for r in runs if r.data.tags.get("forscene.sweep_parent") == "true"]
    children = {r.data.params["held_out"]: r for r in runs if r not in parents}
    assert len(parents) == 1 and set(children) == {"chair", "None"}
    for r in children.values():
        assert r.info.status == "FINISHED"
        assert r.data.tags["mlflow.parentRunId"] == parents[0].info.run_id
        assert r.data.tags["forscene.sweep_id"] == parents[0].data.tags["forscene.sweep_id"]
    train, test = table[table["split"] == "train"], table[table["split"] == "test"]
    held = children["chair"]
    assert held.data.params["n_train"] == str(len(train) - (train["category"] == "chair").sum())
    assert held.data.params["n_test"] == str(len(test))  # the full test split
    assert held.data.params["n_test_held_out"] == str((test["category"] == "chair").sum())
    assert children["None"].data.params["n_train"] == str(len(train))

    preds = pd.read_parquet(tmp_path / "runs" / held.info.run_id / "predictions" / "test_predictions.parquet")
    chair = preds[preds["category"] == "chair"]
    right = (terminated(chair[[f"pred_{t}" for t in range(6)]].to_numpy())
             == terminated(chair[[f"label_{t}" for t in range(6)]].to_numpy())).all(axis=1)
    assert held.data.metrics["test_held_out/exact"] == pytest.approx(right.mean())
    assert held.data.metrics["test_held_out/n"] == len(chair)


# ---------------------------------------------------------------------------------------- grid sweeps


def test_grid_sweep_skips_what_is_finished_on_the_same_config_and_dataset(tiny_dataset, other_dataset, uri,
                                                                              tmp_path):
    runs = tmp_path / "runs"

    def sweep(data, sets=(), seeds=(0, 1)):
        configs = [resolve_config("most_frequent", "quick", {"seed": s, "data": str(data)}, list(sets)) for s in seeds]
        spec = {"models": ["most_frequent"], "seeds": list(seeds), "profile": "quick", "sets": list(sets)}  # the CLI's
        return run_sweep("grid", configs, spec, tracking_uri=uri, runs_dir=runs)

    first = sweep(tiny_dataset)
    again = sweep(tiny_dataset)
    assert [o.status for o in first.outcomes] == ["ran", "ran"]
    assert [o.status for o in again.outcomes] == ["skipped", "skipped"]
    assert [o.run_id for o in again.outcomes] == [o.run_id for o in first.outcomes]
    assert again.parent_run_id == first.parent_run_id  # the same sweep: its parent reopened
    network_key = sweep(tiny_dataset, ["max_steps=5"], seeds=(0,))  # a rule reads no optimisation key
    assert [(o.status, o.run_id) for o in network_key.outcomes] == [("skipped", first.outcomes[0].run_id)]
    other_config = sweep(tiny_dataset, ["train_splits=[train, val]", "model_selection=false"], seeds=(0,))
    assert [o.status for o in other_config.outcomes] == ["ran"]
    assert load_manifest(other_dataset)["dataset_id"] != load_manifest(tiny_dataset)["dataset_id"]
    other_data = sweep(other_dataset, seeds=(0,))
    assert [o.status for o in other_data.outcomes] == ["ran"]
    assert len({o.run_id for s in (first, other_config, other_data) for o in s.outcomes}) == 4
    assert len({s.parent_run_id for s in (first, other_config, other_data)}) == 3

    # the CLI form of the first grid is the same sweep: it reopens its parent and skips both runs
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(["sweep", "--models", "most_frequent", "--seeds", "0,1", "--data", str(tiny_dataset),
                       "--tracking-uri", uri, "--runs-dir", str(runs), "--no-progress"])
    assert rc == 0 and f"parent MLflow run {first.parent_run_id}" in out.getvalue()
    listed = json.loads(Path(MlflowClient(uri).download_artifacts(first.parent_run_id, "sweep.json",
                                                                  str(tmp_path))).read_text())
    assert [(c["seed"], c["status"]) for c in listed["children"]] == [(0, "skipped"), (1, "skipped")]
    children = [r for r in runs_of(uri) if r.data.tags.get("mlflow.parentRunId") == first.parent_run_id]
    assert sorted(r.info.run_id for r in children) == sorted(o.run_id for o in first.outcomes)


def test_the_sweep_resumes_an_unfinished_network_run_of_the_same_config(tiny_dataset, uri, tmp_path, monkeypatch):
    """A run of the config left KILLED in the store (a killed sweep): run_one hands its id to run_experiment's
    resume (whose resumed run equals an uninterrupted one: tests/test_resume.py); a run of another seed is not
    taken; a run without a checkpoint to go on from is started again."""
    import benchmark.train.run as run_module
    from benchmark.errors import CheckpointError
    from benchmark.sweep import config_params
    from benchmark.tracking import Tracker
    from benchmark.train.run import RunResult

    config = resolve_config("resnet_depth", "quick", {"seed": 2, "data": str(tiny_dataset)})
    checksum = load_manifest(tiny_dataset)["dataset_id"]
    tracker = Tracker(uri)
    ids = {}
    for seed in (2, 3):
        other = resolve_config("resnet_depth", "quick", {"seed": seed, "data": str(tiny_dataset)})
        ids[seed] = tracker.start(tags={"forscene.model": "resnet_depth", "dataset.id": checksum})
        tracker.log_params({**config_params(other), "n_train": 1})
        tracker.end("KILLED")
    calls, has_checkpoint = [], [True]

    def fake_run_experiment(config, *, tracking_uri, runs_dir, resume=None, progress=True):
        calls.append(resume)
        if resume is not None and not has_checkpoint[0]:
            raise CheckpointError("no last.ckpt")
        return RunResult(resume or "fresh", tmp_path, tracking_uri, config, {}, {}, 4, 0.0)

    monkeypatch.setattr(run_module, "run_experiment", fake_run_experiment)
    outcome = run_one(config, tracking_uri=uri, runs_dir=tmp_path / "runs")
    assert (outcome.status, outcome.run_id, calls) == ("resumed", ids[2], [ids[2]])
    calls.clear()
    has_checkpoint[0] = False  # killed before its first checkpoint: started again
    outcome = run_one(config, tracking_uri=uri, runs_dir=tmp_path / "runs")
    assert (outcome.status, outcome.run_id, calls) == ("ran", "fresh", [ids[2], None])


def test_a_failing_config_is_reported_and_the_rest_still_runs(tiny_dataset, uri):
    from benchmark.sweep import Outcome

    configs = [resolve_config("most_frequent", "quick", {"seed": s, "data": str(tiny_dataset)}) for s in (0, 1, 2)]

    def runner(config, **kwargs):
        if config.seed == 1:
            raise RuntimeError("out of memory")
        return Outcome(f"fake{config.seed}", "ran", config)

    result = run_sweep("grid", configs, {"models": ["most_frequent"], "seeds": [0, 1, 2]}, tracking_uri=uri,
                       runner=runner)
    assert [o.status for o in result.outcomes] == ["ran", "failed", "ran"]
    assert "out of memory" in result.failed[0].error
    (parent,) = runs_of(uri)
    assert parent.info.status == "FAILED"


@pytest.mark.parametrize("with_stop", [False, True], ids=["local", "engine-with-stop"])
def test_a_signal_stops_the_sweep_and_marks_its_parent_killed(tiny_dataset, uri, tmp_path, with_stop):
    """What a SIGTERM does to a sweep (issue 29): the Interrupted of the run going on (its run id on it) stops the
    loop, a runner's stop() (the Ray engine's) is called and its outcomes recorded, the parent ends KILLED (it
    was FAILED), and sweep.json names the killed runs. (tests/test_signals_ray.py sends the real signal.)"""
    from benchmark.signals import Interrupted
    from benchmark.sweep import Outcome

    configs = [resolve_config("most_frequent", "quick", {"seed": s, "data": str(tiny_dataset)}) for s in (0, 1, 2)]

    class Runner:
        stopped = False

        def __call__(self, config, **kwargs):
            if config.seed == 1:
                e = Interrupted(15)
                e.run_id = "stopped1"
                raise e
            return Outcome(f"fake{config.seed}", "ran", config)

    runner = Runner()
    if with_stop:
        def stop():
            runner.stopped = True
            return [Outcome("stopped2", "killed", configs[2], "stopped by SIGINT")]
        runner.stop = stop
    with pytest.raises(Interrupted):
        run_sweep("grid", configs, {"models": ["most_frequent"], "seeds": [0, 1, 2]}, tracking_uri=uri, runner=runner)
    assert runner.stopped == with_stop
    (parent,) = runs_of(uri)
    assert parent.info.status == "KILLED"
    path = MlflowClient(uri).download_artifacts(parent.info.run_id, "sweep.json", str(tmp_path))
    children = json.loads(Path(path).read_text())["children"]
    assert [(c["run_id"], c["status"]) for c in children] == [("fake0", "ran"), ("stopped1", "killed")] + (
        [("stopped2", "killed")] if with_stop else [])


# ------------------------------------------------------------------------- runs resolved when they start


def test_a_finished_nearest_neighbour_run_is_skipped_unless_its_features_differ(tiny_dataset, uri, tmp_path):
    """A nearest-neighbour run records ``features_from`` resolved (the feature checkpoint's path, its run id in
    ``features_run``), not what the sweep was given (nothing, or a run id): the sweep resolves it the same way
    before matching, so the same features are skipped and other features are not."""
    from conftest import tiny_sets

    runs = tmp_path / "runs"
    feature_config = resolve_config("resnet", "quick", {"seed": 1, "data": str(tiny_dataset), "max_steps": 3},
                                    tiny_sets())
    feature_run = run_one(feature_config, tracking_uri=uri, runs_dir=runs).run_id
    checkpoint = runs / feature_run / "checkpoints" / "best.ckpt"
    copied = tmp_path / "elsewhere" / "best.ckpt"  # the same weights under another path: another features_from
    copied.parent.mkdir()
    shutil.copy(checkpoint, copied)

    def sweep(*features_from):
        sets = ["model_kwargs.nhash=1", "model_kwargs.b=8", *(f"model_kwargs.features_from={f}" for f in features_from)]
        configs = [resolve_config("nearest_neighbour_resnet", "quick", {"seed": 1, "data": str(tiny_dataset)}, sets)]
        spec = {"models": ["nearest_neighbour_resnet"], "seeds": [1], "profile": "quick", "sets": sets}
        (outcome,) = run_sweep("grid", configs, spec, tracking_uri=uri, runs_dir=runs).outcomes
        return outcome.status, outcome.run_id

    status, first = sweep()  # features_from unset: the store's only finished resnet run
    assert status == "ran"
    params = MlflowClient(uri).get_run(first).data.params
    assert params["model_kwargs.features_from"] == str(checkpoint.resolve())
    assert params["model_kwargs.features_run"] == feature_run
    assert sweep() == ("skipped", first)
    assert sweep(feature_run) == ("skipped", first)  # the run id names the same checkpoint
    assert sweep(checkpoint) == ("skipped", first)
    status, other = sweep(copied)
    assert status == "ran" and other != first
    assert sweep(copied) == ("skipped", other)
    assert len([r for r in runs_of(uri) if r.data.tags.get("forscene.model") == "nearest_neighbour_resnet"]) == 2


def test_a_finished_predicted_depth_run_is_skipped_until_a_newer_depth_run(tiny_dataset, uri, tmp_path, monkeypatch):
    """``depth=predicted`` without ``depth_model``: the run records the newest depth run's id; the sweep resolves
    it the same way, so a finished run is skipped while that depth run is the newest, and run again on a newer
    one (its input would differ). Hand-made runs in the store, ``run_experiment`` faked."""
    import time

    import benchmark.train.run as run_module
    from benchmark.depth.train import CHECKPOINT_NAME, DEPTH_EXPERIMENT
    from benchmark.sweep import config_params
    from benchmark.tracking import Tracker
    from benchmark.train.run import RunResult

    checksum = load_manifest(tiny_dataset)["checksum"]
    client = MlflowClient(uri)
    depth_experiment = client.create_experiment(DEPTH_EXPERIMENT)

    def depth_run(name: str) -> str:
        folder = tmp_path / name
        (folder / "checkpoints").mkdir(parents=True)
        (folder / "checkpoints" / CHECKPOINT_NAME).write_bytes(b"")  # resolving looks for the file only
        run = client.create_run(depth_experiment, tags={"forscene.kind": "depth", "dataset.checksum": checksum,
                                                       "forscene.run_dir": str(folder)})
        client.set_terminated(run.info.run_id, "FINISHED")
        time.sleep(0.01)  # the newest by start time
        return run.info.run_id

    first_depth = depth_run("depth_a")
    config = resolve_config("resnet_depth", "quick", {"seed": 0, "data": str(tiny_dataset)}, ["depth=predicted"])
    assert config.depth_model is None
    done = resolve_config("resnet_depth", "quick", {"seed": 0, "data": str(tiny_dataset)},
                          ["depth=predicted", f"depth_model={first_depth}"])
    tracker = Tracker(uri)
    finished = tracker.start(tags={"forscene.model": "resnet_depth",
                                   "dataset.id": load_manifest(tiny_dataset)["dataset_id"]})
    tracker.log_params({**config_params(done), "n_train": 1})  # what run_experiment records: the resolved id
    tracker.end("FINISHED")
    calls = []

    def fake_run_experiment(config, *, tracking_uri, runs_dir, resume=None, progress=True):
        calls.append(config.depth_model)
        return RunResult("fresh", tmp_path, tracking_uri, config, {}, {}, 4, 0.0)

    monkeypatch.setattr(run_module, "run_experiment", fake_run_experiment)
    assert (run_one(config, tracking_uri=uri, runs_dir=tmp_path / "runs").status, calls) == ("skipped", [])
    assert run_one(done, tracking_uri=uri, runs_dir=tmp_path / "runs").run_id == finished
    depth_run("depth_b")
    outcome = run_one(config, tracking_uri=uri, runs_dir=tmp_path / "runs")
    assert (outcome.status, outcome.run_id, calls) == ("ran", "fresh", [None])  # the run resolves it itself
    assert run_one(done, tracking_uri=uri, runs_dir=tmp_path / "runs").run_id == finished  # pinned: still found
