"""eval_mirror: the mirror average of the softmaxes, which batches carry the mirror, and what it refuses."""

import math

import numpy as np
import pytest
import torch

from benchmark.errors import ConfigError
from benchmark.inputs.batch import MIRRORED_CLASS, make_model_inputs, mirrored_model_inputs, raw_batch
from benchmark.labels.directions import NUM_CLASSES, STOP
from benchmark.train.recipe import predict_labels

RIGHT, LEFT, AWAY = 0, 4, 2  # azimuth classes (0 deg right, 90 away, 180 left)


def one_step(probs: dict[int, float]) -> torch.Tensor:
    """(1, 1, C) logits whose softmax is ``probs`` (the rest shared equally)."""
    rest = (1.0 - sum(probs.values())) / (NUM_CLASSES - len(probs))
    p = torch.full((NUM_CLASSES,), rest)
    for k, v in probs.items():
        p[k] = v
    return p.log().view(1, 1, NUM_CLASSES)


def test_the_mirror_vote_is_mapped_back_before_averaging():
    """The push says right 0.40 / left 0.30; its mirror image says right 0.05 / left 0.60, i.e. the push moves
    right with 0.60 (the mirror's left is the push's right). Mean: right (0.40 + 0.60) / 2 = 0.50 against left
    (0.30 + 0.05) / 2 = 0.175, so right; the unmapped mean would pick left (0.45 against 0.225)."""
    push, mirror = one_step({RIGHT: 0.40, LEFT: 0.30}), one_step({RIGHT: 0.05, LEFT: 0.60})
    assert predict_labels(push, mirror)[0, 0].item() == RIGHT
    mirror_of_push_says_away = one_step({AWAY: 0.9})  # away (90 deg) is its own mirror image
    assert predict_labels(one_step({LEFT: 0.5}), mirror_of_push_says_away)[0, 0].item() == AWAY
    assert predict_labels(push)[0, 0].item() == RIGHT  # no mirror: the paper's argmax


def test_the_mirror_average_cuts_at_the_first_stop():
    logits = torch.stack([one_step({RIGHT: 0.9})[0, 0], one_step({STOP: 0.9})[0, 0], one_step({RIGHT: 0.9})[0, 0]])[None]
    assert predict_labels(logits, logits[..., torch.as_tensor(MIRRORED_CLASS)]).tolist() == [[RIGHT, STOP, STOP]]


def test_mirrored_inputs_are_the_mirrored_push_and_leave_the_batch_alone():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (1, 64, 64, 3), dtype=np.uint8)
    raw = raw_batch(rgb, [[10.0, 20.0, 30.0, 40.0]], [[12, 25]], [30.0], [0.5], [[480, 640]])
    before = {k: v.clone() for k, v in raw.items()}
    m = mirrored_model_inputs(raw, depth=False, force_sigma_min_px=6.0)
    assert all(torch.equal(before[k], raw[k]) for k in raw)
    # by hand: the mirror of a push at azimuth 30 deg, pixel u = 12 of 640 is a push at 150 deg, u = 627
    by_hand = raw_batch(rgb[:, :, ::-1].copy(), [[610.0, 20.0, 630.0, 40.0]], [[627, 25]], [150.0], [0.5], [[480, 640]])
    expected = make_model_inputs(by_hand, False, 6.0)
    for key in ("image", "force_image", "force_vector"):
        assert torch.allclose(m[key], expected[key], atol=1e-5), key
    assert math.isclose(float(m["force_vector"][0, 0]), math.cos(math.radians(150)), abs_tol=1e-6)


def test_only_evaluation_batches_carry_the_mirror(tiny_dataset):
    from benchmark.inputs.config import InputConfig
    from benchmark.inputs.datamodule import ForSceneDataModule

    dm = ForSceneDataModule(tiny_dataset, InputConfig(size=64, batch_size=8, eval_mirror=True))
    dm.setup("fit")
    batch, train_batch = next(iter(dm.val_dataloader())), next(iter(dm.train_dataloader()))

    class Stage:  # the trainer's view the data module reads
        training = False

    dm.trainer = Stage()
    assert "mirrored" in dm.on_after_batch_transfer(batch, 0)
    Stage.training = True
    assert "mirrored" not in dm.on_after_batch_transfer(train_batch, 0)


def test_a_regression_averages_its_velocities_with_the_mirrors_mapped_back():
    from benchmark.train.config import resolve_config
    from benchmark.train.recipe import make_recipe

    config = resolve_config("regression_alexnet", sets=["eval_mirror=true", "model_kwargs.fc_width=64"])
    recipe = make_recipe(config, torch.ones(6, NUM_CLASSES))
    right = torch.tensor([0.3, 0.0, 0.0]).expand(1, 6, 3)  # every step +x at 0.3 m/s, well above the stop speed
    # the mirror image predicted moving -x: mapped back it is +x, so the average stays +x and decodes as the push alone
    alone = recipe.decode(right)
    assert torch.equal(recipe.decode(right, -right), alone) and (alone != STOP).all()
    # the mirror image predicted moving +x too: mapped back -x, the average is still: every step stop
    assert (recipe.decode(right, right) == STOP).all()


def test_a_model_that_decodes_its_own_output_without_a_mirror_refuses_eval_mirror():
    from benchmark.train.config import resolve_config
    from benchmark.train.recipe import SequenceRecipe

    class OwnDecoder(torch.nn.Module):  # decodes its own output, has no mirror_output
        def decode_output(self, output):
            return output

    config = resolve_config("alexnet", sets=["eval_mirror=true"])
    with pytest.raises(ConfigError, match="eval_mirror: model 'alexnet' decodes its own output .* has no mirror_output"):
        SequenceRecipe(OwnDecoder(), config, torch.ones(6, NUM_CLASSES))
