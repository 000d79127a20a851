"""The training speed script's per-model step (``speed/bench_training.py``): ``--paper-throughput`` runs
:func:`model_throughput` on CUDA at the paper's size; here the same function runs on the CPU at a tiny size for
every registered network, so a network whose output is not sequence logits (the regression's velocities) goes
through its own loss as in training."""

from __future__ import annotations

import math

import pytest
import torch

from benchmark.registry import list_models
from conftest import TINY_SIZE, load_script

@pytest.fixture(scope="module")
def bench():
    return load_script("speed/bench_training.py")


def test_synthetic_batch_labels_are_its_velocities_quantised(bench):
    from benchmark.labels.directions import STOP, quantise, terminate

    batch = bench.synthetic_batch("regression_alexnet", 8, (TINY_SIZE, TINY_SIZE), torch.Generator().manual_seed(0))
    assert batch["velocities"].shape == (8, 6, 3) and batch["labels"].shape == (8, 6)
    assert batch["labels"].dtype == torch.int64
    assert torch.equal(batch["labels"], terminate(torch.from_numpy(quantise(batch["velocities"].numpy()))))
    assert (batch["labels"] == STOP).any() and (batch["labels"] != STOP).any()


@pytest.mark.parametrize("name", list_models("network"))
def test_every_network_takes_a_training_step_through_its_own_loss(bench, name, monkeypatch):
    """Two tiny optimiser steps per network on the CPU, with autocast and channels-last as on the GPU; the loss
    is the recipe's ``output_loss`` (the model's own where it has one), never the cross entropy on its output."""
    from benchmark.train.recipe import SequenceRecipe

    calls = []
    original = SequenceRecipe.output_loss

    def spy(self, output, batch):
        calls.append(hasattr(self.model, "output_loss"))
        return original(self, output, batch)

    monkeypatch.setattr(SequenceRecipe, "output_loss", spy)
    (row,) = bench.model_throughput(2, device="cpu", profile="paper", models=[name], batch_size=2,
                                    input_size=TINY_SIZE, tiny=True, warmup=0)
    assert row["model"] == name and row["batch"] == 2 and row["size"] == TINY_SIZE and row["device"] == "cpu"
    assert row["images_per_s"] > 0 and math.isfinite(row["loss"])
    assert len(calls) == 2
    if name.startswith("regression_"):
        assert all(calls)  # its smooth L1 on the velocities, not the cross entropy
