"""The beyond-the-paper model (baselines.feedback_net): the object-centred crop, teacher forcing, greedy decoding."""

from __future__ import annotations

import pytest
import torch

from baselines.feedback_net import FeedbackConfig, FeedbackNet, object_crops
from benchmark.labels.directions import NUM_CLASSES, STOP, terminate
from benchmark.registry import model_info

TINY = dict(hidden=32, crop_size=32)


def _batch(b=3, size=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    fv = torch.rand(b, 9, generator=g) - 0.5
    fv[:, 5:9] = torch.tensor([-0.25, -0.25, 0.25, 0.25])  # the central half of the image
    return {"image": torch.rand(b, 5, size, size, generator=g), "force_vector": fv}


def test_crop_reads_the_widened_box_around_its_centre():
    # a 64 x 64 image whose value is its column index + 0.5 (pixel centres): a crop of the box [16, 48) widened
    # 1x is columns 16..48 resampled to 32 px, so output column j (centre j + 0.5) reads 16 + (j + 0.5)
    x = (torch.arange(64, dtype=torch.float32) + 0.5).view(1, 1, 1, 64).expand(1, 1, 64, 64).contiguous()
    fv = torch.zeros(1, 9)
    fv[0, 5:9] = torch.tensor([16 / 64 - 0.5, 16 / 64 - 0.5, 48 / 64 - 0.5, 48 / 64 - 0.5])
    crop = object_crops(x, fv, size=32, context=1.0)
    assert crop.shape == (1, 1, 32, 32)
    expected = 16 + torch.arange(32, dtype=torch.float32) + 0.5
    torch.testing.assert_close(crop[0, 0, 10], expected, atol=1e-4, rtol=0)
    # widened 2x about the centre (32): columns 0..64 at 32 px, two source columns per output column
    wide = object_crops(x, fv, size=32, context=2.0)
    torch.testing.assert_close(wide[0, 0, 10], 2 * torch.arange(32, dtype=torch.float32) + 1.0, atol=1e-4, rtol=0)


def test_teacher_forcing_feeds_the_previous_true_label():
    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**TINY)).train()
    for m in model.modules():  # batch norm in train mode mixes the batch; compare rows of one batch
        if isinstance(m, torch.nn.BatchNorm2d):
            m.eval()
    batch = _batch(b=1)
    a = torch.tensor([[1, 2, 3, 4, 5, STOP]])
    b = a.clone()
    b[0, 2] = 9  # change the label of step 2: only steps 3.. may change
    with torch.no_grad():
        la = model(dict(batch, labels=a))
        lb = model(dict(batch, labels=b))
    assert torch.equal(la[:, :3], lb[:, :3])
    assert not torch.allclose(la[:, 3], lb[:, 3])


def test_eval_decodes_greedily_with_its_own_labels():
    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**TINY)).eval()
    batch = _batch()
    with torch.no_grad():
        free = model(dict(batch, labels=torch.zeros(3, 6, dtype=torch.long)))  # eval: labels are ignored
        own = model.forward_head(model.forward_features(batch), free.argmax(dim=-1))  # fed its own argmax
    torch.testing.assert_close(free, own)
    pred = model.predict(batch)
    assert torch.equal(pred, terminate(free.argmax(dim=-1)))
    assert pred.shape == (3, 6) and ((pred >= 0) & (pred < NUM_CLASSES)).all()


@pytest.mark.parametrize("kwargs", [dict(crop=False), dict(force_image=True, fc_width=64), dict(decoder="paper"),
                                    dict(decoder="steps"), dict(tower="small"), dict(tower="small", global_image=False),
                                    dict(tower="small", dropout=0.5)])
def test_ablation_switches_build_and_run(kwargs):
    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**{**TINY, **kwargs})).eval()
    batch = _batch()
    if kwargs.get("force_image"):
        batch["force_image"] = torch.rand(3, 3, 64, 64)
    assert model(batch).shape == (3, 6, NUM_CLASSES)
    assert (model.crop_tower is None) == (kwargs.get("crop") is False)
    assert (model.image_tower is None) == (kwargs.get("global_image") is False)


def test_steps_decoder_reads_each_step_from_its_own_slice_of_one_linear_layer():
    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**TINY, decoder="steps")).eval()
    features = torch.randn(2, 32)
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
        model.head.bias[3 * NUM_CLASSES + 5] = 1.0  # step 3, class 5
        logits = model.forward_head(features)
    assert logits.shape == (2, 6, NUM_CLASSES)
    assert logits[:, 3].argmax(dim=1).tolist() == [5, 5]
    assert float(logits.abs().sum()) == 2.0  # nothing else is set: no recurrence mixes the steps


def test_small_tower_is_light_and_pools_any_size():
    from baselines.feedback_net import SmallTower

    tower = SmallTower(5).eval()
    assert sum(p.numel() for p in tower.parameters()) < 500_000
    with torch.no_grad():
        assert tower(torch.rand(2, 5, 32, 32)).shape == (2, 256)
        assert tower(torch.rand(2, 5, 64, 48)).shape == (2, 256)


def test_dropout_acts_in_training_only():
    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**TINY, tower="small", decoder="steps", dropout=0.5))
    batch = _batch()
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(batch), model(batch))
    model.train()
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.eval()
    with torch.no_grad():
        assert not torch.equal(model(batch), model(batch))


def test_bad_switches_are_refused():
    with pytest.raises(ValueError, match="decoder"):
        FeedbackConfig(decoder="lstm").check()
    with pytest.raises(ValueError, match="force"):
        FeedbackConfig(force_vector=False, force_image=False).check()
    with pytest.raises(ValueError, match="tower"):
        FeedbackConfig(tower="vgg").check()
    with pytest.raises(ValueError, match="pretrained"):
        FeedbackConfig(tower="small", pretrained="imagenet").check()
    with pytest.raises(ValueError, match="image"):
        FeedbackConfig(global_image=False, crop=False).check()
    with pytest.raises(ValueError, match="dropout"):
        FeedbackConfig(dropout=1.0).check()


def test_registered_beyond_the_paper():
    info = model_info("feedback_resnet_depth")
    assert "beyond the paper" in info["description"].lower()
    assert "force_vector" in info["input_contract"]["inputs"]


# ------------------------------------------------------------------------------------ auxiliary tasks


def _zero_head(head: torch.nn.Linear) -> None:
    with torch.no_grad():
        head.weight.zero_()
        head.bias.zero_()


def test_auxiliary_velocity_loss_is_the_weighted_smooth_l1_of_the_regression_targets():
    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**TINY, tower="small", decoder="steps", aux_velocity=2.0)).eval()
    _zero_head(model.velocity_head)  # predicts 0 m/s everywhere
    batch = _batch(b=2)
    batch["labels"] = torch.tensor([[1, 1, 1, 1, 1, 1], [1, 1, STOP, STOP, STOP, STOP]])
    batch["velocities"] = torch.full((2, 6, 3), 0.5)
    with torch.no_grad():
        out = model(batch)
        loss = model.auxiliary_loss(out, batch)
    assert set(out) == {"logits", "velocity"} and out["velocity"].shape == (2, 6, 3)
    # targets: 0.5 m/s on the 8 moving steps (x 3 components), 0 from the first stop on (4 steps x 3): of 36
    # numbers, 24 differ from the prediction by 0.5 > beta 0.05, smooth L1 = 0.5 - 0.05 / 2 = 0.475 each
    assert float(loss) == pytest.approx(2.0 * 24 * 0.475 / 36, rel=1e-6)


def test_auxiliary_category_loss_ignores_unknown_names():
    import math

    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**TINY, tower="small", decoder="steps", aux_category=0.5)).eval()
    _zero_head(model.category_head)  # uniform over the 50 categories
    batch = _batch(b=3)
    batch["category"] = torch.tensor([4, -1, 7])
    with torch.no_grad():
        out = model(batch)
        assert float(model.auxiliary_loss(out, batch)) == pytest.approx(0.5 * math.log(50), rel=1e-6)
        batch["category"] = torch.tensor([-1, -1, -1])
        assert float(model.auxiliary_loss(out, batch)) == 0.0


def test_recipe_adds_the_auxiliary_loss_and_decodes_only_the_logits():
    from benchmark.train.config import RunConfig
    from benchmark.train.recipe import (
        SequenceRecipe,
        predict_labels,
        weighted_sequence_loss,
    )

    torch.manual_seed(0)
    model = FeedbackNet(FeedbackConfig(**TINY, tower="small", decoder="steps", aux_velocity=1.0, aux_category=1.0))
    recipe = SequenceRecipe(model, RunConfig(model="feedback_resnet_depth"), torch.ones(6, NUM_CLASSES)).eval()
    batch = _batch(b=2)
    batch.update(labels=torch.tensor([[1, STOP, STOP, STOP, STOP, STOP]] * 2), velocities=torch.rand(2, 6, 3),
                 category=torch.tensor([0, 3]))
    with torch.no_grad():
        out = recipe(batch)
        expected = weighted_sequence_loss(out["logits"], batch["labels"], torch.ones(6, NUM_CLASSES))
        expected = expected + model.auxiliary_loss(out, batch)
        assert float(recipe.output_loss(out, batch)) == pytest.approx(float(expected), rel=1e-6)
        assert torch.equal(recipe.decode(out), predict_labels(out["logits"]))
        assert torch.equal(model.predict(batch), predict_labels(out["logits"]))


def test_training_batches_carry_the_pushed_objects_category(tiny_dataset):
    from benchmark.inputs.datamodule import ForSceneDataModule, InputConfig
    from benchmark.scenes.categories import PUSHED_CATEGORIES

    dm = ForSceneDataModule(tiny_dataset, InputConfig(size=64, batch_size=8, hflip=True, seed=0))
    dm.setup("fit")
    split = dm.splits["train"]
    raw = next(iter(dm.train_dataloader()))
    batch = dm.on_after_batch_transfer(raw, 0)
    names = split.table["category"].to_numpy()[batch["row"].numpy()]
    assert batch["category"].tolist() == [PUSHED_CATEGORIES.index(n) for n in names]  # mirroring keeps it


def test_registered_cropforce_resolves_with_its_ablation_switches():
    from benchmark.train.config import resolve_config

    config = resolve_config("cropforce_depth", "quick", None,
                            ["model_kwargs.force_vector=false", "model_kwargs.force_image=true"])
    assert config.lr == 1e-3  # the quick profile's cropforce* entry
    assert config.model_kwargs["force_image"] is True and config.model_kwargs["force_vector"] is False
    model = FeedbackNet(FeedbackConfig(**{**TINY, "tower": "small", "decoder": "steps", "force_vector": False,
                                          "force_image": True, "fc_width": 64})).eval()
    batch = _batch()
    batch["force_image"] = torch.rand(3, 3, 64, 64)
    assert model(batch).shape == (3, 6, NUM_CLASSES)
    assert "beyond the paper" in model_info("cropforce")["description"].lower()
    assert "depth" not in model_info("cropforce")["input_contract"]["inputs"]
