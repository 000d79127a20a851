"""Several devices: ``forscene-bench run --set devices=2 --set strategy=ddp`` as two CPU processes (gloo) on a tiny
dataset whose 21 test pushes do not split evenly (each process's shard is padded with a repeat), checked against
one process predicting the run's own checkpoint; the ``devices`` / ``strategy`` checks; the merge of the shards."""

from __future__ import annotations

import json
import math
import os
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import few_outcomes, tiny_sets

from benchmark import cli
from benchmark.errors import ConfigError
from benchmark.train.config import resolve_config

ODD_SCENES, ODD_SEED = 5, 8  # a procedural build of 90 train, 18 val and 21 test pushes


@pytest.fixture(scope="module")
def odd_dataset(tmp_path_factory):
    from benchmark.data.build import BuildConfig, build_dataset
    from benchmark.sources import ProceduralSource

    out = tmp_path_factory.mktemp("data") / "forscene-odd"
    config = BuildConfig(seed=ODD_SEED, outcomes=few_outcomes())
    manifest = build_dataset(ProceduralSource(scenes=ODD_SCENES), out, config, workers=1, progress=False)
    by_split = manifest["counts"]["pushes_by_split"]
    assert all(by_split.get(s, 0) > 0 for s in ("train", "val", "test")), by_split
    assert by_split["test"] % 2 == 1, f"the test split must not split evenly over 2 processes: {by_split}"
    return out


@pytest.mark.parametrize("sets, match", [
    (["devices=0"], r"devices must be >= 1"),
    (["devices=two"], r"devices must be an integer"),
    (["devices=true"], r"devices must be an integer"),
    (["accelerator=cpu", "devices=2"], r"devices=2 needs a DDP strategy: set strategy=ddp"),
    (["devices=2", "strategy=ddp_spawn"], r"strategy must be one of auto, ddp, .*spawned or forked DDP is not supp"),
    (["strategy=fsdp"], r"strategy must be one of auto, ddp, ddp_find_unused_parameters_true; got 'fsdp'"),
])
def test_devices_and_strategy_are_checked(sets, match):
    with pytest.raises(ConfigError, match=match):
        resolve_config("resnet_depth", "quick", sets=sets)


@pytest.mark.skipif(torch.cuda.device_count() > 8, reason="a machine with more than 8 GPUs")
def test_more_gpus_than_the_machine_has():
    match = r"this machine has \d+ GPU" if torch.cuda.is_available() else r"no such device on this machine"
    with pytest.raises(ConfigError, match=match):
        resolve_config("resnet_depth", "quick", sets=["accelerator=gpu", "devices=9", "strategy=ddp"])


def test_bad_devices_refused_before_any_run(capsys, in_tmp, odd_dataset):
    rc = cli.main(["run", "--model", "resnet_depth", "--data", str(odd_dataset), "--set", "devices=2"])
    _, err = capsys.readouterr()
    assert rc == 2 and "strategy=ddp" in err and "Traceback" not in err
    assert not (in_tmp / "runs").exists()


def test_merge_shards_keeps_each_row_once():
    from benchmark.inputs.datamodule import EpochBatches
    from benchmark.train.recipe import merge_shards

    n = 5
    shards = [np.concatenate(EpochBatches(n, 2, shuffle=False, rank=r, world_size=2)._plan()) for r in (0, 1)]
    assert [s.tolist() for s in shards] == [[0, 2, 4], [1, 3, 3]]  # rank 1 padded with a repeat of its last row
    rows = torch.as_tensor(np.concatenate(shards))
    preds = (rows[:, None] * 10 + torch.arange(6)[None, :])  # (6, 6): each row's own prediction
    assert torch.equal(merge_shards(rows, preds, n), torch.arange(n)[:, None] * 10 + torch.arange(6)[None, :])
    with pytest.raises(ValueError, match="cover 5 distinct rows of 6"):
        merge_shards(rows, preds, 6)


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def test_two_cpu_processes_log_what_one_process_predicts(odd_dataset, tmp_path, capfd):
    import yaml
    from mlflow.entities import ViewType
    from mlflow.tracking import MlflowClient

    from benchmark.data.format import labels_of
    from benchmark.eval.metrics import evaluate
    from benchmark.eval.outcomes import evaluation_inputs
    from benchmark.inputs.datamodule import ForSceneDataModule
    from benchmark.train.config import RunConfig
    from benchmark.train.recipe import (
        build_trainer,
        gather_predictions,
        make_recipe,
        needs_depth,
    )

    uri, runs = "sqlite:///" + str(tmp_path / "mlflow.db"), tmp_path / "runs"
    sets = tiny_sets(threads=1, eval_batch_size=8, accelerator="cpu", devices=2, strategy="ddp")
    rc = cli.main(["run", "--model", "resnet_depth", "--data", str(odd_dataset), "--tracking-uri", uri,
                   "--runs-dir", str(runs), "--max-steps", "4", "--seed", "3", "--no-progress",
                   *[a for s in sets for a in ("--set", s)]])
    out, err = capfd.readouterr()
    assert rc == 0, err[-3000:]
    assert out.count("MLflow run id:") == 1  # printed by rank zero only (a worker's stdout is discarded)

    client = MlflowClient(uri)
    exp = client.get_experiment_by_name("forscene-bench")
    found = client.search_runs([exp.experiment_id], run_view_type=ViewType.ALL)
    assert len(found) == 1, [r.info.run_id for r in found]  # one MLflow run for the two processes
    run = found[0]
    assert run.info.status == "FINISHED"
    assert run.data.params["devices"] == "2" and run.data.params["strategy"] == "ddp"
    assert [p.name for p in runs.iterdir() if p.is_dir()] == [run.info.run_id]
    assert not {"MASTER_PORT", "LOCAL_RANK", "WORLD_SIZE"} & set(os.environ)  # rank zero's environment restored
    assert not torch.distributed.is_initialized()

    # one process predicts the test split with the run's checkpoint
    run_dir = runs / run.info.run_id
    config = RunConfig.from_dict(yaml.safe_load((run_dir / "config.yaml").read_text()))
    config.devices, config.strategy = 1, "auto"
    dm = ForSceneDataModule(odd_dataset, replace(config.input, depth=needs_depth(config.model)))
    dm.setup("fit")
    test = dm.splits["test"].table
    recipe = make_recipe(config, dm.class_weights(config.class_weight_power), pretrained="none")
    trainer = build_trainer(config, None, progress=False)
    batches = trainer.predict(recipe, datamodule=dm, ckpt_path=str(run_dir / "checkpoints" / "best.ckpt"))
    single = gather_predictions(trainer, batches, len(test)).numpy()  # (21, 6)
    metrics = evaluate(labels_of(test), single, test["category"].to_numpy(), **evaluation_inputs(odd_dataset, test))

    logged = pd.read_parquet(run_dir / "predictions" / "test_predictions.parquet")
    assert logged["push_id"].tolist() == test["push_id"].tolist()
    assert (logged[[f"pred_{t}" for t in range(6)]].to_numpy() == single).all()
    assert {k: v for k, v in run.data.metrics.items() if k.startswith("test/")}.keys() == {f"test/{k}" for k in metrics}
    assert all(_same(run.data.metrics[f"test/{k}"], float(v)) for k, v in metrics.items()), (run.data.metrics, metrics)
    saved = json.loads((run_dir / "metrics" / "test_metrics.json").read_text())["model"]
    assert all(_same(float(saved[k]), float(v)) for k, v in metrics.items())
