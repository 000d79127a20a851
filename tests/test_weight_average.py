"""The weight average (``ema_decay``): what it averages, what evaluation and checkpoints use, what it refuses."""

import contextlib
import io
import re
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from benchmark.errors import ConfigError
from benchmark.train.config import RunConfig, check_config
from benchmark.train.recipe import SequenceRecipe, load_checkpoint, needs_depth
from tests.conftest import tiny_sets


class Affine(torch.nn.Module):
    """A network with one weight: logits = w * features (B, 6, 18)."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor(1.0))

    def forward(self, batch):
        return self.w * batch["x"]


def recipe(decay: float) -> SequenceRecipe:
    config = RunConfig(model="alexnet")
    config.ema_decay = decay
    return SequenceRecipe(Affine(), config, torch.ones(6, 18))


def test_the_average_follows_the_ema_recurrence():
    """After steps with raw weights 2, 4, 8 and decay 0.5 the average is the first, then 0.5 a + 0.5 w:
    2 -> 3 -> 5.5 (by hand)."""
    r = recipe(0.5)
    for w, expected in ((2.0, 2.0), (4.0, 3.0), (8.0, 5.5)):
        with torch.no_grad():
            r.model.w.fill_(w)
        r.on_train_batch_end(None, None, 0)
        assert float(r.ema.module.w) == pytest.approx(expected)
    assert r.model.w.item() == 8.0  # the raw weight is left as the optimiser left it


def test_evaluation_uses_the_average_and_training_the_raw_weights():
    r = recipe(0.5)
    with torch.no_grad():
        r.model.w.fill_(2.0)
    r.on_train_batch_end(None, None, 0)
    with torch.no_grad():
        r.model.w.fill_(6.0)  # average 2, raw 6
    batch = {"x": torch.ones(1, 6, 18)}
    r.train()
    assert float(r(batch)[0, 0, 0]) == 6.0
    r.eval()
    assert float(r(batch)[0, 0, 0]) == 2.0


def test_the_optimiser_steps_only_the_raw_weights():
    r = recipe(0.9)
    opt = r.configure_optimizers()["optimizer"]
    params = [p for g in opt.param_groups for p in g["params"]]
    assert len(params) == 1 and params[0] is r.model.w
    assert not any(p.requires_grad for p in r.ema.parameters())


def test_no_average_by_default():
    r = recipe(0.0)
    assert r.ema is None and RunConfig().ema_decay == 0.0


@pytest.mark.parametrize("decay", [-0.1, 1.0, 1.5])
def test_bad_decay_is_a_config_error(decay):
    config = RunConfig(model="alexnet")
    config.ema_decay = decay
    with pytest.raises(ConfigError, match=f"ema_decay must be in \\[0, 1\\).*got {decay}"):
        check_config(config)


def test_a_weight_averaged_run_tests_and_predicts_with_its_average(tiny_dataset, mlflow_store, tmp_path):
    """A tiny run with ema_decay: its best checkpoint holds both weights, ``load_checkpoint`` returns the
    average (not the raw weights), and the run's test predictions are that average's."""
    from benchmark import cli
    from benchmark.inputs.datamodule import ForSceneDataModule
    from benchmark.train.recipe import build_trainer, gather_predictions, make_recipe

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = cli.main(["run", "--model", "alexnet", "--data", str(tiny_dataset), "--tracking-uri", mlflow_store,
                       "--runs-dir", str(tmp_path), "--max-steps", "6", "--seed", "1", "--no-progress",
                       *sum((["--set", s] for s in tiny_sets(ema_decay=0.5)), [])])
    assert rc == 0, out.getvalue()
    run_id = re.search(r"MLflow run id: (\w+)", out.getvalue()).group(1)
    run_dir = tmp_path / run_id
    ckpt = torch.load(run_dir / "checkpoints" / "best.ckpt", map_location="cpu", weights_only=True)["state_dict"]
    raw = {k[len("model."):]: v for k, v in ckpt.items() if k.startswith("model.")}
    avg = {k[len("ema.module."):]: v for k, v in ckpt.items() if k.startswith("ema.module.")}
    assert raw.keys() == avg.keys() and int(ckpt["ema.n_averaged"]) >= 1
    assert any(not torch.equal(raw[k], avg[k]) for k in raw)  # six steps apart: the two differ
    model, config = load_checkpoint(run_dir / "checkpoints" / "best.ckpt")
    assert config.ema_decay == 0.5
    assert all(torch.equal(v, avg[k]) for k, v in model.state_dict().items())

    # the average alone, in a recipe without one, predicts what the run logged
    plain = replace(config, ema_decay=0.0)
    dm = ForSceneDataModule(tiny_dataset, replace(plain.input, depth=needs_depth(plain.model)))
    dm.setup("fit")
    r = make_recipe(plain, dm.class_weights(plain.class_weight_power), pretrained="none")
    r.model.load_state_dict(model.state_dict())
    trainer = build_trainer(plain, None, progress=False)
    ours = gather_predictions(trainer, trainer.predict(r, datamodule=dm), len(dm.splits["test"])).numpy()
    logged = pd.read_parquet(run_dir / "predictions" / "test_predictions.parquet")
    assert logged["push_id"].tolist() == dm.splits["test"].table["push_id"].tolist()
    assert np.array_equal(logged[[f"pred_{t}" for t in range(6)]].to_numpy(), ours)
