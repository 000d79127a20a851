"""MLflow: a run in a temporary SQLite store holds params, tags, metrics and artifacts; resume; store choice."""

from __future__ import annotations

import cv2
import pandas as pd
import pytest
import pytorch_lightning as pl
import yaml
from mlflow.tracking import MlflowClient

from benchmark.data.format import FORMAT_VERSION, load_manifest
from benchmark.train.run import run_experiment
from benchmark.tracking import default_tracking_uri, resolve_tracking_uri
from benchmark.train.config import resolve_config
from conftest import tiny_sets


@pytest.fixture(scope="module")
def run(tiny_run):
    assert tiny_run["rc"] == 0, tiny_run["stdout"]
    client = MlflowClient(tracking_uri=tiny_run["uri"])
    return client, client.get_run(tiny_run["run_id"]), tiny_run


def test_cli_prints_the_table_and_the_run_id(run):
    _, r, info = run
    out = info["stdout"]
    assert f"MLflow run id: {r.info.run_id}" in out
    for row in ("exact", "exact_moving", "knear_1", "edit_1", "most_frequent", "force_direction", "resnet_depth"):
        assert row in out
    assert r.info.status == "FINISHED"


def test_run_holds_the_resolved_config_as_params(run):
    _, r, _ = run
    p = r.data.params
    assert p["model"] == "resnet_depth" and p["profile"] == "quick" and p["seed"] == "3"
    assert p["max_steps"] == "6" and p["input_size"] == "64" and p["batch_size"] == "16"
    assert p["model_kwargs.hidden"] == "32" and p["model_kwargs.fc_width"] == "64"
    assert {"lr", "lr_final", "optimizer", "class_weight_power", "pretrained"} <= set(p)


def test_run_records_the_pushes_it_used(run, tiny_dataset):
    from benchmark.data.format import load_pushes

    _, r, _ = run
    counts = load_pushes(tiny_dataset)["split"].value_counts()  # counted here from the table, not by the run
    assert [r.data.params[f"n_{s}"] for s in ("train", "val", "test")] == [str(counts[s]) for s in ("train", "val", "test")]


def test_run_holds_the_provenance_tags(run, tiny_dataset):
    _, r, _ = run
    t = r.data.tags
    manifest = load_manifest(tiny_dataset)
    assert t["dataset.checksum"] == manifest["checksum"]
    assert t["dataset.format_version"] == FORMAT_VERSION
    assert t["package.version"] and t["seed"] == "3"
    assert "git.commit" in t  # a commit hash, or "None" outside a git checkout
    assert t["hardware"].startswith(("CPU", "GPU")) and t["hardware.cpu_count"]


def test_run_holds_per_epoch_and_final_metrics(run):
    client, r, _ = run
    m = r.data.metrics
    train_loss = client.get_metric_history(r.info.run_id, "train/loss")
    assert len(train_loss) >= 2 and len({h.step for h in train_loss}) == len(train_loss)  # one per epoch
    assert len(client.get_metric_history(r.info.run_id, "val/exact")) >= 2
    for key in ("test/exact", "test/exact_moving", "test/knear_4", "test/edit_5", "test/exact_ci_low", "test/n",
                "floor/most_frequent/exact", "floor/force_direction/exact"):
        assert key in m
    assert 0.0 <= m["test/exact"] <= 1.0 and m["global_step"] == 6
    assert any(k.startswith("test/exact_cat/") for k in m)


def test_run_holds_the_artifacts(run):
    client, r, _ = run

    def walk(path=None):
        for f in client.list_artifacts(r.info.run_id, path):
            yield from (walk(f.path) if f.is_dir else [f.path])

    names = set(walk())
    assert {"config.yaml", "checkpoints/best.ckpt", "predictions/test_predictions.parquet",
            "figures/fig5a_knear.png", "figures/fig5b_edit.png", "figures/fig6_samples.png",
            "metrics/test_metrics.json"} <= names
    local = client.download_artifacts(r.info.run_id, "")
    config = yaml.safe_load(open(f"{local}/config.yaml"))
    assert config["model"] == "resnet_depth" and config["max_steps"] == 6
    for png in ("fig5a_knear", "fig5b_edit", "fig6_samples"):
        image = cv2.imread(f"{local}/figures/{png}.png")
        assert image is not None and min(image.shape[:2]) > 100
    preds = pd.read_parquet(f"{local}/predictions/test_predictions.parquet")
    assert list(preds.columns) == ["push_id", "category", *[f"pred_{t}" for t in range(6)],
                                   *[f"label_{t}" for t in range(6)]]
    assert preds["push_id"].is_unique and int(r.data.metrics["test/n"]) == len(preds)


def test_each_artifact_is_stored_once(run):
    """A local store's artifact is the run folder's file itself (a hard link): a checkpoint's bytes are on
    disk once, not once in runs/<id>/ and again in mlartifacts/."""
    import os
    from pathlib import Path
    from urllib.parse import urlparse

    client, r, tiny = run
    store = Path(urlparse(r.info.artifact_uri).path)
    run_dir = Path(r.data.tags["forscene.run_dir"])
    pairs = [("checkpoints/best.ckpt", "checkpoints/best.ckpt"), ("config.yaml", "config.yaml"),
             ("predictions/test_predictions.parquet", "predictions/test_predictions.parquet"),
             ("figures/fig6_samples.png", "figures/fig6_samples.png")]
    for artifact, own in pairs:
        a, b = (store / artifact).stat(), (run_dir / own).stat()
        assert (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino), artifact
        assert a.st_nlink >= 2
    assert os.path.getsize(run_dir / "checkpoints" / "best.ckpt") > 0


# -------------------------------------------------------------------------------------------------- resume


class Kill(Exception):
    """Stands in for the process dying mid-run."""


class KillAt(pl.Callback):
    def __init__(self, step: int):
        self.step = step

    def on_train_batch_end(self, trainer, *args):
        if trainer.global_step >= self.step:
            raise Kill(f"killed at step {trainer.global_step}")


def test_resume_ends_with_the_same_step_count(tiny_dataset, mlflow_store, tmp_path):
    runs = tmp_path / "runs"

    def config():
        return resolve_config("alexnet", "quick", {"data": str(tiny_dataset), "max_steps": 8, "seed": 5},
                              tiny_sets(val_every_n_epochs=100))

    full = run_experiment(config(), tracking_uri=mlflow_store, runs_dir=runs, progress=False)
    assert full.global_step == 8
    with pytest.raises(Kill):
        run_experiment(config(), tracking_uri=mlflow_store, runs_dir=runs, progress=False, callbacks=[KillAt(5)])
    client = MlflowClient(tracking_uri=mlflow_store)
    killed = [r for r in client.search_runs([client.get_experiment_by_name("forscene-bench").experiment_id])
              if r.info.status == "FAILED" and r.data.tags.get("forscene.model") == "alexnet"]
    assert len(killed) == 1
    assert (runs / killed[0].info.run_id / "checkpoints" / "last.ckpt").is_file()
    resumed = run_experiment(config(), tracking_uri=mlflow_store, runs_dir=runs, progress=False, resume="latest")
    assert resumed.run_id == killed[0].info.run_id  # the same MLflow run, continued
    assert resumed.global_step == full.global_step == 8
    r = client.get_run(resumed.run_id)
    assert r.info.status == "FINISHED" and r.data.metrics["global_step"] == 8


def test_tracking_uri_precedence(monkeypatch, tmp_path):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert resolve_tracking_uri(None, tmp_path / "runs") == default_tracking_uri(tmp_path / "runs")
    assert default_tracking_uri(tmp_path / "runs") == "sqlite:///" + str(tmp_path / "runs" / "mlflow.db")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://tracking.example:5000")
    assert resolve_tracking_uri(None, tmp_path) == "http://tracking.example:5000"
    assert resolve_tracking_uri("sqlite:///x.db", tmp_path) == "sqlite:///x.db"
