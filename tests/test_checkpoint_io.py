"""Checkpoints are written atomically: a write that fails midway leaves the previous checkpoint whole."""

from __future__ import annotations

import pytest
import torch

from benchmark.train.recipe import atomic_checkpoint_io


def test_checkpoint_is_written_and_no_temporary_is_left(tmp_path):
    io = atomic_checkpoint_io()
    path = tmp_path / "checkpoints" / "last.ckpt"
    io.save_checkpoint({"step": 7, "w": torch.arange(3.0)}, path)
    loaded = torch.load(path, weights_only=True)
    assert loaded["step"] == 7 and torch.equal(loaded["w"], torch.arange(3.0))
    assert [p.name for p in path.parent.iterdir()] == ["last.ckpt"]


def test_a_write_killed_midway_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    from lightning_fabric.plugins.io import torch_io

    io = atomic_checkpoint_io()
    path = tmp_path / "last.ckpt"
    io.save_checkpoint({"step": 1}, path)
    before = path.read_bytes()

    def half_write(checkpoint, filepath):  # writes part of the file, then dies (as a kill during torch.save)
        with open(filepath, "wb") as f:
            f.write(before[: len(before) // 2])
        raise OSError("disk went away")

    monkeypatch.setattr(torch_io, "_atomic_save", half_write)
    with pytest.raises(OSError, match="disk went away"):
        io.save_checkpoint({"step": 2}, path)
    assert path.read_bytes() == before  # the old checkpoint, whole
    assert torch.load(path, weights_only=True)["step"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]  # the half-written temporary is gone


def test_trainer_uses_the_atomic_checkpoint_io(tmp_path):
    from benchmark.train.config import RunConfig
    from benchmark.train.recipe import build_trainer

    trainer = build_trainer(RunConfig(model="alexnet", max_steps=1, accelerator="cpu"), tmp_path, progress=False)
    assert type(trainer.strategy.checkpoint_io).__name__ == "AtomicCheckpointIO"
