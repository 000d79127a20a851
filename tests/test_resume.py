"""Resume that really resumes: a run killed mid-epoch and resumed with --resume ends with the same weights,
metrics and predictions as the same run left alone (tiny AlexNet with depth, dropout and mirror flips on)."""

from __future__ import annotations

import json

import pandas as pd
import pytest
import torch
from pytorch_lightning import Callback

from benchmark.train.config import RunConfig
from benchmark.train.run import run_experiment
from conftest import TINY_SIZE

MAX_STEPS = 10
KILL_AT = 7  # killed after step 7 trained, before its checkpoint: last.ckpt holds step 6


class Killed(Exception):
    """What the kill raises (a KeyboardInterrupt would make Lightning ignore SIGINT for the whole session)."""


class KillAt(Callback):
    def __init__(self, step: int):
        self.step = step

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            raise Killed(f"killed at step {self.step}")


def config(data) -> RunConfig:
    return RunConfig.from_dict({
        "model": "alexnet_depth", "data": str(data), "seed": 5, "input_size": TINY_SIZE, "batch_size": 8,
        "eval_batch_size": 16, "max_steps": MAX_STEPS, "checkpoint_every_n_steps": 2, "val_every_n_epochs": 1,
        "hflip": True, "optimizer": "adamw", "lr": 1e-3, "lr_final": 1e-4, "threads": 2,
        "model_kwargs": {"hidden": 32, "fc_width": 64}})


def outputs(result):
    ckpt = torch.load(result.run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    preds = pd.read_parquet(result.run_dir / "predictions" / "test_predictions.parquet")
    metrics = json.loads((result.run_dir / "metrics" / "test_metrics.json").read_text())
    return ckpt, preds, metrics


def test_killed_mid_epoch_and_resumed_equals_uninterrupted(tiny_dataset, tmp_path):
    uri = "sqlite:///" + str(tmp_path / "mlflow.db")
    whole = run_experiment(config(tiny_dataset), tracking_uri=uri, runs_dir=tmp_path / "whole", progress=False)

    with pytest.raises(Killed):
        run_experiment(config(tiny_dataset), tracking_uri=uri, runs_dir=tmp_path / "killed", progress=False,
                       callbacks=[KillAt(KILL_AT)])
    (killed_dir,) = (tmp_path / "killed").iterdir()
    saved = torch.load(killed_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert saved["global_step"] == KILL_AT - 1
    position = saved["ForSceneDataModule"]
    assert 0 < position["batches_done"], f"the checkpoint should fall inside an epoch, got {position}"

    resumed = run_experiment(config(tiny_dataset), tracking_uri=uri, runs_dir=tmp_path / "killed", progress=False,
                             resume="latest")
    assert resumed.run_id == killed_dir.name and resumed.global_step == whole.global_step == MAX_STEPS

    (a_ckpt, a_preds, a_metrics), (b_ckpt, b_preds, b_metrics) = outputs(whole), outputs(resumed)
    assert a_ckpt["state_dict"].keys() == b_ckpt["state_dict"].keys()
    for key, value in a_ckpt["state_dict"].items():
        assert torch.equal(value, b_ckpt["state_dict"][key]), key  # bit for bit
    pd.testing.assert_frame_equal(a_preds, b_preds)
    assert a_metrics == b_metrics
