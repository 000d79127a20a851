"""The paper's Table 1 baselines end to end on the tiny dataset: the regression trained and tested through the
CLI, the nearest neighbour on the features of a tiny trained `resnet` (checked against a brute-force search
written here), `predict` from its saved index, and the refusals (no such run, another tower, another dataset,
no trained network, a missing index file) that leave nothing behind."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pandas as pd
import pytest
import torch

from benchmark import cli
from benchmark.data.format import labels_of, load_pushes
from benchmark.labels.directions import describe, quantise, terminate
from conftest import TINY_SIZE, tiny_sets

SETS = [arg for s in tiny_sets() for arg in ("--set", s)]
INDEX_SETS = ["--set", "model_kwargs.nhash=1", "--set", "model_kwargs.b=8", "--set", "model_kwargs.nflip=8"]
# one 8-bit table probed at every bucket (sum_k C(8, k) = 256 probes): every training code is a candidate, so
# multi-index hashing must return the exhaustive nearest neighbour


def run_cli(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def run_id_of(out: str) -> str:
    return next(line.split(": ", 1)[1] for line in out.splitlines() if line.startswith("MLflow run id: "))


def all_runs(uri: str) -> list:
    from benchmark.tracking import Tracker

    t = Tracker(uri)
    return t.client.search_runs([t.experiment_id], max_results=1000)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> dict:
    """This module's own MLflow store and runs folder (the refusals count its runs)."""
    folder = tmp_path_factory.mktemp("table1")
    return {"uri": "sqlite:///" + str(folder / "mlflow.db"), "runs": folder / "runs"}


@pytest.fixture(scope="module")
def resnet_run(store, tiny_dataset) -> str:
    """A tiny `resnet` CNN-RNN trained for 3 steps: the feature network of the nearest-neighbour tests."""
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(["run", "--model", "resnet", "--data", str(tiny_dataset), "--tracking-uri", store["uri"],
                       "--runs-dir", str(store["runs"]), "--max-steps", "3", "--seed", "1", "--no-progress", *SETS])
    assert rc == 0
    return run_id_of(out.getvalue())


def split_inputs(dataset, split: str, config):
    """(model batch of every push of the split, in table order, unmirrored; the split's table), made as the
    run ``config`` trained on (input size, force blob)."""
    from benchmark.inputs.datamodule import ForSceneDataModule, InputConfig

    assert config.size == (TINY_SIZE, TINY_SIZE)
    dm = ForSceneDataModule(dataset, InputConfig(size=config.size, force_sigma_min_px=config.force_sigma_min_px))
    dm.setup("fit")
    part = dm.splits[split]
    return dm.on_after_batch_transfer(part.__getitems__(list(range(len(part)))), 0), part.table


# ------------------------------------------------------------------------------------------- regression


@pytest.fixture(scope="module")
def regression_run(store, tiny_dataset) -> dict:
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(["run", "--model", "regression_resnet", "--data", str(tiny_dataset), "--tracking-uri",
                       store["uri"], "--runs-dir", str(store["runs"]), "--max-steps", "4", "--no-progress", *SETS,
                       "--set", "eval_mirror=false"])  # the push alone: decoded below by hand (the mirror average of a
    # regression: tests/test_eval_mirror.py)
    return {"rc": rc, "err": err.getvalue(), "run_id": run_id_of(out.getvalue()) if rc == 0 else None}


def test_regression_run_through_the_cli(store, tiny_dataset, regression_run):
    from benchmark.tracking import Tracker
    from benchmark.train.recipe import load_checkpoint

    assert regression_run["rc"] == 0, regression_run["err"]
    run_id = regression_run["run_id"]
    run = Tracker(store["uri"]).get_run(run_id)
    assert run.info.status == "FINISHED" and run.data.params["model"] == "regression_resnet"
    assert math.isfinite(run.data.metrics["train/loss"]) and "val/exact" in run.data.metrics
    run_dir = store["runs"] / run_id
    model, config = load_checkpoint(run_dir / "checkpoints" / "best.ckpt")
    batch, test = split_inputs(tiny_dataset, "test", config)
    with torch.no_grad():
        v = model(batch).numpy()  # (N, 6, 3) predicted velocities, m/s
    expected = terminate(quantise(v))  # the dataset's own quantiser, then cut at the first stop
    preds = pd.read_parquet(run_dir / "predictions" / "test_predictions.parquet")
    assert preds["push_id"].tolist() == test["push_id"].tolist()
    np.testing.assert_array_equal(preds[[f"pred_{t}" for t in range(6)]].to_numpy(), expected)
    exact = float((expected == labels_of(test)).all(axis=1).mean())
    assert run.data.metrics["test/exact"] == pytest.approx(exact)


# ------------------------------------------------------------------------------------- nearest neighbour


def brute_force(train_f: np.ndarray, test_f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Hamming nearest, cosine nearest) training index of each test push, ties to the lower index."""
    median = np.median(train_f, axis=0)
    a, q = train_f > median, test_f > median  # (N, D), (Q, D) bits
    hamming = (q[:, None, :] != a[None, :, :]).sum(axis=2)  # (Q, N)
    unit_test, unit_train = (f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-30)
                             for f in (test_f.astype(np.float64), train_f.astype(np.float64)))
    cosine = unit_test @ unit_train.T  # (Q, N)
    return hamming.argmin(axis=1), cosine.argmax(axis=1)  # argmin / argmax: the first (lowest) index on ties


@pytest.fixture(scope="module")
def nn_run(store, tiny_dataset, resnet_run) -> dict:
    """nearest_neighbour_resnet seed 1 without features_from: it finds the store's only finished resnet run (seed 1)."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(["run", "--model", "nearest_neighbour_resnet", "--data", str(tiny_dataset), "--tracking-uri",
                       store["uri"], "--runs-dir", str(store["runs"]), "--seed", "1", "--no-progress", *INDEX_SETS])
    return {"rc": rc, "out": out.getvalue(), "err": err.getvalue(),
            "run_id": run_id_of(out.getvalue()) if rc == 0 else None}


def test_nearest_neighbour_on_a_trained_resnet(nn_run, store, tiny_dataset, resnet_run):
    from benchmark.tracking import Tracker
    from benchmark.train.recipe import load_checkpoint

    assert nn_run["rc"] == 0, nn_run["err"]
    assert f"features I from resnet run {resnet_run} (profile quick, seed 1)" in nn_run["err"]
    run = Tracker(store["uri"]).get_run(nn_run["run_id"])
    assert run.info.status == "FINISHED"
    model, config = load_checkpoint(store["runs"] / resnet_run / "checkpoints" / "best.ckpt")
    (train_b, train), (test_b, test) = split_inputs(tiny_dataset, "train", config), split_inputs(tiny_dataset, "test", config)
    with torch.no_grad():
        train_f, test_f = model.forward_features(train_b).numpy(), model.forward_features(test_b).numpy()
    hamming, cosine = brute_force(train_f, test_f)
    truth, train_labels = labels_of(test), labels_of(train)
    preds = pd.read_parquet(store["runs"] / nn_run["run_id"] / "predictions" / "test_predictions.parquet")
    np.testing.assert_array_equal(preds[[f"pred_{t}" for t in range(6)]].to_numpy(), train_labels[hamming])
    m = run.data.metrics
    assert m["test/exact"] == pytest.approx(float((train_labels[hamming] == truth).all(axis=1).mean()))
    assert m["test_flat/exact"] == m["test/exact"]  # every code probed: hashing loses nothing here
    assert m["test_cosine/exact"] == pytest.approx(float((train_labels[cosine] == truth).all(axis=1).mean()))
    assert "nearest_neighbour_resnet (cosine)" in nn_run["out"]  # the printed table shows the three searches
    model_dir = store["runs"] / nn_run["run_id"] / "model"
    assert {"neighbours.faissbin", "neighbours_cosine.faiss", "neighbours.npz", "neighbours.json",
            "rule_state.json"} <= {p.name for p in model_dir.iterdir()}
    assert run.data.params["model_kwargs.features_run"] == resnet_run


def test_predict_reloads_the_index(capsys, tmp_path, nn_run, store, tiny_dataset):
    assert nn_run["rc"] == 0, nn_run["err"]
    run_dir = store["runs"] / nn_run["run_id"]
    preds = pd.read_parquet(run_dir / "predictions" / "test_predictions.parquet").set_index("push_id")
    test = load_pushes(tiny_dataset).query("split == 'test'").reset_index(drop=True)
    r = test.iloc[2]
    query = ["predict", "--image", tiny_dataset / r.rgb_path, "--box", f"{r.box_x0},{r.box_y0},{r.box_x1},{r.box_y1}",
             "--point", f"{r.impact_u},{r.impact_v}", "--azimuth", r.azimuth_deg, "--impulse",
             math.hypot(r.force_x, r.force_y), "--out", tmp_path / "nn.png"]
    rc, out, err = run_cli(capsys, *query, "--checkpoint", run_dir / "model")
    assert rc == 0, err
    assert out.startswith("model nearest_neighbour_resnet")
    steps = [line.split(": ", 1)[1] for line in out.splitlines() if line.strip().startswith("step ")]
    assert steps == describe([int(preds.loc[r.push_id, f"pred_{t}"]) for t in range(6)])
    broken = tmp_path / "model"
    shutil.copytree(run_dir / "model", broken)
    (broken / "neighbours.faissbin").unlink()
    rc, _, err = run_cli(capsys, *query, "--checkpoint", broken)
    assert rc == 2 and "index file missing" in err and "neighbours.faissbin" in err


def test_features_from_a_run_id_or_its_checkpoint(store, tiny_dataset, resnet_run):
    from benchmark.data.format import load_manifest
    from benchmark.registry import model_entry
    from benchmark.tracking import Tracker
    from benchmark.train.config import resolve_config

    checkpoint = (store["runs"] / resnet_run / "checkpoints" / "best.ckpt").resolve()
    for value in (resnet_run, checkpoint):
        config = resolve_config("nearest_neighbour_resnet", "quick", {"data": str(tiny_dataset)},
                                [f"model_kwargs.features_from={value}", "model_kwargs.nflip=1"])
        kwargs = model_entry(config.model).factory.prepare(config, Tracker(store["uri"]), load_manifest(tiny_dataset))
        assert kwargs == {"features_from": str(checkpoint), "features_run": resnet_run, "nflip": 1}


def fake_run(uri: str, tags: dict, status: str = "FINISHED") -> str:
    """A run in the store with only these tags (what the refusals look at)."""
    from benchmark.tracking import Tracker

    t = Tracker(uri)
    run_id = t.start(run_name="hand-made", tags=tags)
    t.end(status)
    return run_id


@pytest.mark.parametrize("case", ["no such run", "another tower", "regression checkpoint", "another dataset",
                                  "unfinished", "nothing trained", "another seed only"])
def test_refusals_name_the_problem_and_leave_nothing(case, capsys, store, tmp_path, tiny_dataset, resnet_run,
                                                     regression_run):
    from benchmark.data.format import load_manifest

    uri, runs = store["uri"], store["runs"]
    model, value = "nearest_neighbour_resnet", None
    if case == "no such run":
        value, match = "0123abcd", "features_from=0123abcd: neither a checkpoint file nor a run"
    elif case == "another tower":
        model, value, match = "nearest_neighbour_alexnet", resnet_run, "a run of 'resnet'; nearest_neighbour_alexnet"
    elif case == "regression checkpoint":
        value = runs / regression_run["run_id"] / "checkpoints" / "best.ckpt"
        match = "a run of 'regression_resnet'"
    elif case in ("another dataset", "unfinished"):
        checksum = load_manifest(tiny_dataset)["checksum"]
        other = "f" * 64 if case == "another dataset" else checksum
        value = fake_run(uri, {"forscene.model": "resnet", "dataset.checksum": other,
                               "forscene.run_dir": str((runs / resnet_run).resolve())},
                         "FINISHED" if case == "another dataset" else "KILLED")
        match = "trained on another dataset (checksum ffffffffffff" if case == "another dataset" else \
            "the run is KILLED, not FINISHED"
    elif case == "another seed only":  # seed 0 (the default) and the store's resnet is of seed 1
        match = ("nearest_neighbour_resnet seed 0 reads a 'resnet' of the same seed, and "
                 f"{uri} has finished ones of seed 1 only")
    else:
        uri, runs = "sqlite:///" + str(tmp_path / "empty.db"), tmp_path / "runs"
        match = "train one first: forscene-bench run --model resnet --data"
    before, folders = len(all_runs(uri)), set(runs.iterdir()) if runs.exists() else set()
    sets = ["--set", f"features_from={value}"] if value is not None else []
    rc, _, err = run_cli(capsys, "run", "--model", model, "--data", tiny_dataset, "--tracking-uri", uri,
                         "--runs-dir", runs, "--no-progress", *sets)
    assert rc == 2 and match in err, err
    assert len(err.strip().splitlines()) == 1
    assert len(all_runs(uri)) == before and (set(runs.iterdir()) if runs.exists() else set()) == folders
