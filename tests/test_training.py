"""The recipe: profiles and config resolution, the paper's loss, fast_dev_run of every registered model on the
tiny dataset, and the pipeline learning (overfitting 32 training pushes)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from benchmark.registry import list_models
from benchmark.errors import ConfigError
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH, STOP
from benchmark.inputs.datamodule import ForSceneDataModule, InputConfig
from benchmark.train.config import RunConfig, flat_params, resolve_config
from benchmark.train.recipe import build_trainer, make_recipe, needs_depth, set_determinism, weighted_sequence_loss
from conftest import TINY_SIZE

TINY_KWARGS = {"hidden": 32, "fc_width": 64}


def tiny_config(model: str, **kw) -> RunConfig:
    values = dict(input_size=TINY_SIZE, batch_size=8, eval_batch_size=64, max_steps=2, threads=2,
                  model_kwargs=dict(TINY_KWARGS))
    values.update(kw)
    return RunConfig.from_dict({"model": model, **values})


def data_module(dataset, config: RunConfig, **kw) -> ForSceneDataModule:
    dm = ForSceneDataModule(dataset, InputConfig(size=config.size, depth=needs_depth(config.model),
                                                 batch_size=config.batch_size, eval_batch_size=config.eval_batch_size,
                                                 seed=config.seed, **kw))
    dm.prepare_data()
    dm.setup("fit")
    return dm


# ------------------------------------------------------------------------------------------- profiles


def test_quick_profile_is_the_cpu_default():
    c = resolve_config("resnet_depth")
    assert c.profile == "quick" and c.pretrained == "none"
    assert max(c.size) <= 96 and c.max_steps <= 2000
    assert c.model_kwargs  # a narrowed network (documented in configs/quick.yaml)


@pytest.mark.parametrize("model", ["alexnet", "alexnet_depth", "resnet", "resnet_depth", "cropforce_depth"])
def test_quick_profile_tests_the_last_weights(model, tmp_path):
    """docs/protocol.md: every network trains on train for a fixed number of steps and tests its last weights;
    it validates every 400 steps only to record (no checkpoint is chosen by validation)."""
    from pytorch_lightning.callbacks import ModelCheckpoint

    c = resolve_config(model)
    assert c.model_selection is False and c.train_splits == ["train"]
    trainer = build_trainer(c, tmp_path, progress=False)
    assert trainer.limit_val_batches == 1.0 and trainer.val_check_interval == 400
    saved = [cb.filename for cb in trainer.callbacks if isinstance(cb, ModelCheckpoint)]
    assert saved == ["last"]  # no "best" checkpoint


def test_quick_profile_gives_the_resnets_smaller_batches_and_the_fused_optimiser():
    """configs/quick.yaml: for the 10-minute budget the four take fused AdamW steps, and the ResNets batches of 16
    (the AlexNets 32; the runs of README "Floors and ceilings"); warm-up, mirror, protocol and schedule are the same."""
    alex, res = resolve_config("alexnet_depth"), resolve_config("resnet_depth")
    assert res.batch_size == resolve_config("resnet").batch_size == 16
    assert alex.batch_size == resolve_config("alexnet").batch_size == 32
    assert resolve_config("cropforce_depth").fused_optimizer is False
    for key in ("max_steps", "fused_optimizer", "force_warmup_steps", "eval_mirror", "model_selection", "lr", "lr_final"):
        assert getattr(res, key) == getattr(alex, key), key


@pytest.mark.parametrize("model, size, batch, steps", [("alexnet", 227, 128, 15000), ("alexnet_depth", 227, 128, 15000),
                                                       ("resnet", 224, 96, 35000), ("resnet_depth", 224, 96, 35000)])
def test_paper_profile_is_the_papers_recipe(model, size, batch, steps):
    c = resolve_config(model, "paper")
    assert (c.input_size, c.batch_size, c.max_steps) == (size, batch, steps)
    assert (c.optimizer, c.lr, c.lr_final, c.pretrained) == ("sgd", 1e-2, 1e-4, "imagenet")
    assert c.class_weight_power == 1.0 and c.model_kwargs == {}  # full-size network, inverse frequency
    assert c.train_splits == ["train", "val"] and c.model_selection is False  # data_trainval, no selection


def test_val_cannot_both_train_and_select(tiny_dataset):
    with pytest.raises(ConfigError, match="cannot select the model"):
        resolve_config("alexnet", "quick", sets=["train_splits=[train, val]", "model_selection=true"])
    with pytest.raises(ConfigError, match="test split"):
        resolve_config("alexnet", "paper", sets=["train_splits=[train, test]"])
    with pytest.raises(ConfigError, match="list of distinct splits"):
        resolve_config("alexnet", "quick", sets=["train_splits=[train, trian]"])


def test_train_val_protocol_trains_on_both_splits(tiny_dataset):
    from benchmark.data.format import load_pushes

    c = resolve_config("alexnet", "quick", {"data": str(tiny_dataset)}, ["train_splits=[train, val]", "model_selection=false"])
    dm = ForSceneDataModule(tiny_dataset, c.input)
    dm.setup("fit")
    counts = load_pushes(tiny_dataset)["split"].value_counts()
    assert len(dm.splits["train"]) == counts["train"] + counts["val"] and len(dm.splits["test"]) == counts["test"]
    trainer = build_trainer(c, None, progress=False)
    assert trainer.limit_val_batches == 0  # no validation: the last weights are tested


def test_overrides_win_in_order(tmp_path):
    c = resolve_config("alexnet", "paper", {"seed": 7, "max_steps": 10, "pretrained": None},
                       ["batch_size=4", "model_kwargs.hidden=12", "input_size=[64, 80]", "gradient_clip=1"])
    assert (c.seed, c.max_steps, c.batch_size, c.pretrained) == (7, 10, 4, "imagenet")
    assert c.model_kwargs == {"hidden": 12} and c.size == (64, 80) and c.gradient_clip == 1.0
    assert flat_params(c)["model_kwargs.hidden"] == "12"
    profile = tmp_path / "mine.yaml"
    profile.write_text("defaults:\n  lr: 0.5\nmodels:\n  'alex*':\n    lr: 0.25\n")
    assert resolve_config("alexnet", str(profile)).lr == 0.25
    assert resolve_config("resnet", str(profile)).lr == 0.5


@pytest.mark.parametrize("sets, match", [(["nonsense=1"], "unknown config key 'nonsense'"),
                                         (["batch_size=many"], "batch_size must be an integer"),
                                         (["max_steps=0"], "max_steps must be >= 1"),
                                         (["optimizer=rmsprop"], "optimizer must be")])
def test_bad_overrides_are_config_errors(sets, match):
    with pytest.raises(ConfigError, match=match):
        resolve_config("alexnet", "quick", sets=sets)


def test_unknown_profile_lists_the_known_ones():
    with pytest.raises(ConfigError, match="known profiles: .*paper.*quick"):
        resolve_config("alexnet", "turbo")


# ------------------------------------------------------------------------------------------------ loss


def test_loss_is_the_papers_weighted_cross_entropy():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, SEQUENCE_LENGTH, NUM_CLASSES, generator=g)
    labels = torch.randint(0, NUM_CLASSES, (3, SEQUENCE_LENGTH), generator=g)
    q = torch.rand(SEQUENCE_LENGTH, NUM_CLASSES, generator=g) + 0.5
    log_o = torch.log_softmax(logits, dim=-1)
    by_hand = 0.0
    for b in range(3):  # E(V, O) = -1/T sum_t q_t(v_t) log o_t[v_t], then the batch mean
        by_hand += -sum(q[t, labels[b, t]] * log_o[b, t, labels[b, t]] for t in range(SEQUENCE_LENGTH)) / SEQUENCE_LENGTH
    assert weighted_sequence_loss(logits, labels, q).item() == pytest.approx(by_hand.item() / 3, rel=1e-5)
    ones = torch.ones(SEQUENCE_LENGTH, NUM_CLASSES)
    plain = torch.nn.functional.cross_entropy(logits.reshape(-1, NUM_CLASSES), labels.reshape(-1))
    assert weighted_sequence_loss(logits, labels, ones).item() == pytest.approx(plain.item(), rel=1e-5)


def test_learning_rate_goes_from_lr_to_lr_final():
    c = tiny_config("alexnet", max_steps=100, lr=1e-2, lr_final=1e-4)
    recipe = make_recipe(c, np.ones((SEQUENCE_LENGTH, NUM_CLASSES)))
    opt = recipe.configure_optimizers()
    sched = opt["lr_scheduler"]["scheduler"]
    assert opt["lr_scheduler"]["interval"] == "step"
    lrs = []
    for _ in range(101):
        lrs.append(opt["optimizer"].param_groups[0]["lr"])
        opt["optimizer"].step()
        sched.step()
    assert lrs[0] == pytest.approx(1e-2) and lrs[100] == pytest.approx(1e-4) and lrs[50] == pytest.approx(1e-3)
    assert all(a > b for a, b in zip(lrs, lrs[1:]))
    assert isinstance(opt["optimizer"], torch.optim.SGD) and opt["optimizer"].defaults["momentum"] == 0.9


@pytest.mark.parametrize("optimizer", ["adamw", "sgd"])
def test_fused_optimizer_takes_the_same_steps_to_rounding(optimizer):
    """fused_optimizer=true (the quick profile's ResNets, for speed) is torch's fused kernel of the same update:
    after 5 steps on the same gradients the weights agree with the unfused optimiser's to float rounding."""
    weights = {}
    for fused in (False, True):
        torch.manual_seed(0)
        c = tiny_config("alexnet", optimizer=optimizer, lr=1e-3, lr_final=1e-4, max_steps=5, fused_optimizer=fused)
        recipe = make_recipe(c, np.ones((SEQUENCE_LENGTH, NUM_CLASSES)))
        opt = recipe.configure_optimizers()["optimizer"]
        assert opt.defaults["fused"] is (True if fused else None)
        params = [p for p in recipe.parameters() if p.requires_grad]
        start = torch.cat([p.detach().flatten() for p in params])
        g = torch.Generator().manual_seed(1)
        for _ in range(5):
            for p in params:
                p.grad = torch.randn(p.shape, generator=g)
            opt.step()
        weights[fused] = torch.cat([p.detach().flatten() for p in params])
        assert (weights[fused] - start).abs().max() > 1e-4  # the steps moved the weights
    torch.testing.assert_close(weights[True], weights[False], rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------------- every registered model


@pytest.mark.parametrize("name", list_models("network"))
def test_fast_dev_run_every_registered_model(name, tiny_dataset):
    set_determinism(0, threads=2)
    config = tiny_config(name)
    dm = data_module(tiny_dataset, config)
    recipe = make_recipe(config, dm.class_weights())
    trainer = build_trainer(config, None, progress=False, fast_dev_run=True)
    trainer.fit(recipe, datamodule=dm)
    assert trainer.global_step == 1
    assert math.isfinite(float(trainer.callback_metrics["train/loss"]))
    assert "val/exact" in trainer.callback_metrics
    trainer.test(recipe, datamodule=dm, verbose=False)
    assert set(recipe.test_metrics) == {"test/exact", "test/exact_moving", "test/knear_1", "test/edit_1"}
    (out,) = trainer.predict(recipe, datamodule=dm)  # fast_dev_run: one batch
    preds = out["pred"]
    assert preds.shape == (min(config.eval_batch_size, len(dm.splits["test"])), SEQUENCE_LENGTH)
    assert ((preds >= 0) & (preds <= STOP)).all()
    assert torch.equal(out["row"], torch.arange(len(preds)))


# ------------------------------------------------------------------------------------- the model learns


def test_overfits_32_training_pushes(tiny_dataset):
    """The whole pipeline (cache, force images, masks, loss, optimiser, Lightning loop) fits 32 pushes.

    A narrow AlexNet (fc6 / fc7 256, 256 hidden units) with dropout off: memorising is the point here.
    """
    set_determinism(0, threads=2)
    steps = 250
    config = tiny_config("alexnet", batch_size=32, max_steps=steps, optimizer="adamw", lr=1e-3, lr_final=1e-4,
                         weight_decay=0.0, class_weight_power=0.0, force_sigma_min_px=2.0, val_every_n_epochs=10_000,
                         model_kwargs={"hidden": 256, "fc_width": 256, "input_init_std": 0.02})
    dm = data_module(tiny_dataset, config, train_limit=32, force_sigma_min_px=2.0)
    assert len(dm.splits["train"]) == 32
    recipe = make_recipe(config, dm.class_weights(config.class_weight_power))
    for m in recipe.modules():
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    trainer = build_trainer(config, None, progress=False, limit_val_batches=0)
    trainer.fit(recipe, datamodule=dm)
    assert trainer.global_step == steps
    recipe.eval()
    batch = dm.on_after_batch_transfer(dm.splits["train"].__getitems__(list(range(32))), 0)
    with torch.no_grad():
        preds = recipe.model.predict(batch)
    exact = (preds == batch["labels"]).all(dim=1).float().mean().item()
    assert exact >= 0.9, f"exact accuracy on the 32 training pushes after {steps} steps: {exact:.2f}"


def test_run_config_holds_its_input_config_and_round_trips():
    import yaml

    from benchmark.train.config import config_yaml

    c = resolve_config("alexnet_depth", "quick", {"seed": 4}, ["input_size=[64, 96]", "batch_size=12", "hflip=false"])
    assert isinstance(c.input, InputConfig)
    assert (c.input.size, c.input.batch_size, c.input.hflip, c.input.seed) == ([64, 96], 12, False, 4)
    assert (c.input_size, c.batch_size, c.seed, c.size) == ([64, 96], 12, 4, (64, 96))  # the flat names
    saved = yaml.safe_load(config_yaml(c))  # config.yaml of a run, and a checkpoint's hyper-parameters
    assert list(saved)[:10] == ["profile", "model", "model_kwargs", "pretrained", "data", "default_scenes", "seed",
                                "input_size", "batch_size", "eval_batch_size"]
    assert "input" not in saved and saved["input_size"] == [64, 96] and saved["batch_size"] == 12
    again = RunConfig.from_dict(saved)
    assert again == c and again.to_dict() == c.to_dict() and config_yaml(again) == config_yaml(c)
    assert flat_params(again) == flat_params(c) and flat_params(c)["input_size"] == "[64, 96]"
    nested = RunConfig.from_dict({"model": "alexnet", "input": {"size": 32, "batch_size": 3}})
    assert (nested.input_size, nested.batch_size) == (32, 3)
    with pytest.raises(ConfigError, match="unknown input key"):
        RunConfig.from_dict({"input": {"sizes": 3}})


def test_progress_is_plain_lines_in_a_log():
    import io
    from types import SimpleNamespace

    from benchmark.train.progress import LogLines, progress_callbacks

    class Tty(io.StringIO):
        def isatty(self):
            return True

    assert progress_callbacks(True, Tty()) == (True, [])  # a terminal: Lightning's bar
    assert progress_callbacks(False, io.StringIO()) == (False, [])
    log = io.StringIO()
    bar, (lines,) = progress_callbacks(True, log)
    assert bar is False and isinstance(lines, LogLines)
    opt = SimpleNamespace(param_groups=[{"lr": 1e-3}])
    trainer = SimpleNamespace(max_steps=40, global_step=0, current_epoch=0, optimizers=[opt], sanity_checking=False,
                              callback_metrics={"val/exact": torch.tensor(0.25)})
    lines.on_train_start(trainer, None)
    for step in range(1, 41):
        trainer.global_step = step
        lines.on_train_batch_end(trainer, None, {"loss": torch.tensor(2.0)}, None, step - 1)
    lines.on_validation_end(trainer, None)
    text = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert len(text) == 21 and text[0].startswith("[forscene-bench] step 2/40 (5%)") and "train/loss 2.0000" in text[0]
    assert text[-2].startswith("[forscene-bench] step 40/40 (100%)") and "val/exact 0.2500" in text[-1]
