"""The training recipe: the LightningModule around any registered model, the Trainer, checkpoints.

The recipe (:class:`SequenceRecipe`, "system apart from model"): the model is any registered network with
``forward(batch) -> (B, 6, 18)`` logits; the loss is the paper's E(V, O) = -1/T sum_t q_t(v_t) log o_t[v_t]
over the 6 stop-padded steps, averaged over the batch, with q_t from :func:`benchmark.inputs.datamodule.class_weights`;
SGD (momentum, weight decay) with a learning rate decaying geometrically, step by step, from ``lr`` to
``lr_final`` at ``max_steps``; greedy decoding cut at the first stop for validation and test.

A network whose output is not sequence logits brings its own loss and decoder (the regression baseline's six
velocities): ``model.output_loss(output, batch) -> scalar`` replaces the cross entropy and
``model.decode_output(output) -> (B, 6) int64`` the argmax, in training, validation, test and predict alike
(:meth:`SequenceRecipe.output_loss`, :meth:`SequenceRecipe.decode`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytorch_lightning as pl
import torch
import torch.nn.functional as F

from benchmark.errors import CheckpointError, ConfigError
from benchmark.eval.metrics import evaluate
from benchmark.files.atomic import atomic_path
from benchmark.inputs.batch import MIRRORED_CLASS
from benchmark.labels.directions import terminate
from benchmark.registry import create_model, model_entry, model_info
from benchmark.train.config import RunConfig
from benchmark.train.progress import progress_callbacks

# ------------------------------------------------------------------------------------------ the model


def needs_depth(model_name: str) -> bool:
    """Whether the registered model reads the depth channel (its input contract)."""

    return "depth" in model_info(model_name)["input_contract"]["inputs"]


def build_model(config: RunConfig, pretrained: str | None = None):
    """The registered network of ``config`` (``pretrained`` overrides ``config.pretrained``, e.g. "none" when
    the weights come from a checkpoint anyway)."""
    kwargs = dict(config.model_kwargs)
    spec = config.pretrained if pretrained is None else pretrained
    if str(spec).lower() != "none":
        kwargs["pretrained"] = spec
    try:
        return create_model(config.model, **kwargs)
    except TypeError as e:
        raise ConfigError(f"model {config.model!r}: bad model_kwargs {kwargs} ({e})") from None
    except ValueError as e:  # e.g. pretrained with a narrowed fc6 / fc7
        raise ConfigError(f"model {config.model!r}: {e}") from None


# ------------------------------------------------------------------------------------------ the recipe


def weighted_sequence_loss(logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The paper's E(V, O): ``logits`` (B, T, C), ``labels`` (B, T), ``weights`` q (T, C) -> scalar.

    -1/T sum_t q_t(v_t) log softmax(logits_t)[v_t], averaged over the batch.
    """
    b, t, c = logits.shape
    nll = F.cross_entropy(logits.reshape(b * t, c).float(), labels.reshape(b * t), reduction="none").view(b, t)
    q = weights[torch.arange(t, device=labels.device)[None, :], labels]  # (B, T) q_t(v_t)
    return (q * nll).mean()


def predict_labels(logits: torch.Tensor, mirrored: torch.Tensor | None = None) -> torch.Tensor:
    """Greedy decoding: argmax per step, every step after the first stop is stop. (B, T) int64.

    ``mirrored`` (B, T, C): the logits of the same pushes seen in a mirror (``eval_mirror``); the argmax is then
    of the mean of the two softmaxes, the mirror's classes mapped back (``inputs.batch.MIRRORED_CLASS``, its own
    inverse: the mirror's "left" is the push's "right")."""

    if mirrored is None:
        return terminate(logits.argmax(dim=-1))

    back = torch.as_tensor(MIRRORED_CLASS, device=logits.device)
    probs = logits.float().softmax(dim=-1) + mirrored.float().softmax(dim=-1)[..., back]
    return terminate(probs.argmax(dim=-1))


class SequenceRecipe(pl.LightningModule):
    """The paper's recipe around any registered model: weighted cross entropy, SGD, greedy decoding (or the
    model's own ``output_loss`` / ``decode_output`` where it defines them).

    Validation and test metrics are computed on the predictions of *all* processes (``self.all_gather``, then
    one row each: the data module pads the evaluation shards with repeats), so they are the same on one GPU
    or several. ``predict_step`` returns ``{"row", "pred"}`` per batch (``trainer.predict`` gives this process's
    test predictions; :func:`gather_predictions` those of all processes, each row once). Every checkpoint also holds the global random states (python, numpy, torch, CUDA), restored
    on load, so a resumed run draws the same dropout masks as the uninterrupted one.
    """

    def __init__(self, model: torch.nn.Module, config: RunConfig, class_weights):
        super().__init__()
        self.model = model
        self.config = config
        class_weights = torch.as_tensor(class_weights, dtype=torch.float32)  # (T, C) q_t
        self.save_hyperparameters({"config": config.to_dict()})  # in every checkpoint: rebuilds the model
        self.register_buffer("class_weights", class_weights)
        self._outputs: dict[str, list] = {"val": [], "test": []}
        self.val_metrics: dict[str, float] = {}
        self.last_validation: dict | None = None  # the newest validation's per-push arrays (protocol.ValidationRecord)
        self.test_metrics: dict[str, float] = {}
        if config.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)
        self.ema = None  # config.ema_decay > 0: the weight average that validation, checkpoints' tests and predict use
        if config.ema_decay > 0:
            from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

            self.ema = AveragedModel(self.model, multi_avg_fn=get_ema_multi_avg_fn(config.ema_decay), use_buffers=True)
            self.ema.requires_grad_(False)  # not a parameter of the optimiser (configure_optimizers) nor of DDP
        if config.eval_mirror and hasattr(self.model, "decode_output") and not hasattr(self.model, "mirror_output"):
            raise ConfigError(f"eval_mirror: model {config.model!r} decodes its own output (not sequence logits) and "
                              "has no mirror_output, so there is no mirror average to take; set eval_mirror=false")

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The training network's output; in evaluation (``not self.training``) the weight average's where there is
        one (``ema_decay``)."""
        if self.config.channels_last:
            batch = {k: (v.contiguous(memory_format=torch.channels_last) if v.ndim == 4 else v)
                     for k, v in batch.items()}
        net = self.ema.module if self.ema is not None and not self.training else self.model
        return net(batch)  # (B, T, C) logits, or the model's own output (see output_loss)

    def on_train_batch_end(self, outputs, batch, batch_idx) -> None:
        if self.ema is not None:  # after the optimiser step (automatic optimisation)
            self.ema.update_parameters(self.model)

    def _logits(self, output: torch.Tensor) -> torch.Tensor:
        """The sequence logits in ``output``: the model's ``sequence_logits(output)`` if it has one (a model with
        auxiliary outputs after the logits), else the output itself."""
        return self.model.sequence_logits(output) if hasattr(self.model, "sequence_logits") else output

    def output_loss(self, output: torch.Tensor, batch) -> torch.Tensor:
        """The model's ``output_loss(output, batch)`` if it has one, else the paper's weighted cross entropy on
        the sequence logits, plus the model's ``auxiliary_loss(output, batch)`` where it has one."""
        if hasattr(self.model, "output_loss"):
            return self.model.output_loss(output, batch)
        loss = weighted_sequence_loss(self._logits(output), batch["labels"], self.class_weights)
        if hasattr(self.model, "auxiliary_loss"):
            loss = loss + self.model.auxiliary_loss(output, batch)
        return loss

    def decode(self, output: torch.Tensor, mirrored: torch.Tensor | None = None) -> torch.Tensor:
        """(B, T) int64 labels: the model's ``decode_output(output)`` if it has one, else greedy argmax (of the
        mean with the mirror image's softmax when ``mirrored``, the model's output on ``batch["mirrored"]``)."""
        if hasattr(self.model, "decode_output"):  # mirror average: of the outputs, the mirror's mapped back
            if mirrored is not None:
                output = (output + self.model.mirror_output(mirrored)) / 2
            return self.model.decode_output(output)
        return predict_labels(self._logits(output), None if mirrored is None else self._logits(mirrored))

    def _decode_batch(self, batch, output: torch.Tensor) -> torch.Tensor:
        """The decoded labels of an evaluation batch whose ``output`` is computed (eval_mirror: its mirror's too)."""
        return self.decode(output, self(batch["mirrored"]) if "mirrored" in batch else None)

    def training_step(self, batch, batch_idx):
        loss = self.output_loss(self(batch), batch)
        self.log("train/loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=len(batch["labels"]),
                 sync_dist=True)
        return loss

    def _eval_step(self, batch, stage: str) -> None:
        output = self(batch)
        loss = self.output_loss(output, batch)
        self.log(f"{stage}/loss", loss, on_step=False, on_epoch=True, batch_size=len(batch["labels"]), sync_dist=True)
        if "mirrored" in batch:  # eval_mirror: the protocol's mirror average, and the push alone beside it
            pred, plain = self.decode(output, self(batch["mirrored"])), self.decode(output)
        else:
            pred = plain = self.decode(output)
        self._outputs[stage].append((batch["row"], pred, batch["labels"], plain))

    def validation_step(self, batch, batch_idx):
        self._eval_step(batch, "val")

    def test_step(self, batch, batch_idx):
        self._eval_step(batch, "test")

    def predict_step(self, batch, batch_idx, dataloader_idx: int = 0) -> dict[str, torch.Tensor]:
        """Decoded labels of one batch: ``{"row": (B,) rows of the split, "pred": (B, 6) int64}`` on the CPU."""
        return {"row": batch["row"].cpu(), "pred": self._decode_batch(batch, self(batch)).cpu()}

    def _gather(self, stage: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(predictions, labels, predictions without test-time augmentation) of the stage over every process, one
        per split row, in row order (CPU)."""
        rows, preds, labels, plain = (torch.cat(x) for x in zip(*self._outputs[stage]))
        self._outputs[stage] = []
        if self.trainer.world_size > 1:  # (world, n, ...) -> (world * n, ...): every process's rows
            rows, preds, labels, plain = (t.flatten(0, 1) for t in self.all_gather((rows, preds, labels, plain)))
        rows, first = unique_first(rows)
        return preds[first].cpu(), labels[first].cpu(), plain[first].cpu()

    def _epoch_metrics(self, stage: str) -> dict[str, float]:
        """``{stage}/exact`` ... of the protocol's predictions; with ``eval_mirror`` also ``{stage}/no_tta/exact`` ...,
        the same weights without the mirror average (what validation compares the two protocols by)."""

        preds, labels, plain = self._gather(stage)
        keys = ("exact", "exact_moving", "knear_1", "edit_1")
        m = evaluate(labels.numpy(), preds.numpy())
        out = {f"{stage}/{k}": float(m[k]) for k in keys}
        if self.config.eval_mirror:
            m = evaluate(labels.numpy(), plain.numpy())
            out.update({f"{stage}/no_tta/{k}": float(m[k]) for k in keys})
        if stage == "val":
            self.last_validation = {"pred": preds.numpy(), "pred_no_tta": plain.numpy(), "labels": labels.numpy()}
        return out

    def on_validation_epoch_end(self) -> None:
        if self._outputs["val"]:
            self.val_metrics = self._epoch_metrics("val")
            self.log_dict(self.val_metrics, prog_bar=False)  # the same on every process: no sync needed

    def on_test_epoch_end(self) -> None:
        if self._outputs["test"]:
            self.test_metrics = self._epoch_metrics("test")
            self.log_dict(self.test_metrics)

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        checkpoint["rng_states"] = rng_states()

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        if "rng_states" in checkpoint:
            set_rng_states(checkpoint["rng_states"])

    def configure_optimizers(self):
        c = self.config
        if c.optimizer == "sgd":
            opt = torch.optim.SGD(self.model.parameters(), lr=c.lr, momentum=c.momentum, weight_decay=c.weight_decay,
                                  fused=c.fused_optimizer or None)
        else:
            opt = torch.optim.AdamW(self.model.parameters(), lr=c.lr, betas=(c.momentum, 0.999),
                                    weight_decay=c.weight_decay, fused=c.fused_optimizer or None)
        ratio, steps = c.lr_final / c.lr, max(1, c.max_steps)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: ratio ** (min(s, steps) / steps))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}


def unique_first(rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sorted distinct values of ``rows`` (N,) and the index of the first occurrence of each."""
    values, inverse = torch.unique(rows, sorted=True, return_inverse=True)
    positions = torch.arange(len(rows), device=rows.device)
    first = torch.full((len(values),), len(rows), dtype=torch.long, device=rows.device)
    return values, first.scatter_reduce(0, inverse, positions, reduce="amin")


def merge_shards(rows: torch.Tensor, preds: torch.Tensor, n: int) -> torch.Tensor:
    """(n, ...) predictions in row order from the ``rows`` (M,) and ``preds`` (M, ...) of every process, each row
    once (the evaluation shards are padded with repeats, ``inputs.datamodule.EpochBatches``: the first is kept).
    ValueError unless the rows are exactly 0 .. n - 1."""
    values, first = unique_first(rows)
    if len(values) != n or not torch.equal(values.cpu(), torch.arange(n)):
        missing = sorted(set(range(n)) - set(values.cpu().tolist()))
        raise ValueError(f"gathered predictions cover {len(values)} distinct rows of {n} "
                         f"(missing {missing[:5]}, rows {values.min().item() if len(values) else None}.."
                         f"{values.max().item() if len(values) else None})")
    return preds[first]


def gather_predictions(trainer, batches: list[dict], n: int) -> torch.Tensor:
    """``trainer.predict``'s batches (``{"row", "pred"}``, this process's rows) -> (n, 6) int64 on the CPU: the
    predictions of every process (``strategy.all_gather``; the shards have equal lengths), each row once, in
    split-row order. One process: its own batches in row order."""
    rows = torch.cat([b["row"] for b in batches])  # (M,)
    preds = torch.cat([b["pred"] for b in batches])  # (M, 6)
    if trainer.world_size > 1:  # (world, M, ...) -> (world * M, ...); NCCL gathers on the device
        device = trainer.strategy.root_device
        rows, preds = (trainer.strategy.all_gather(t.to(device)).flatten(0, 1).cpu() for t in (rows, preds))
    return merge_shards(rows, preds, n)


def rng_states() -> dict:
    """The global random states a training step draws from (python, numpy, torch CPU, every CUDA device)."""
    import random

    import numpy as np

    kind, key, pos, has_gauss, gauss = np.random.get_state()
    states = {"python": random.getstate(), "numpy": [kind, key.tolist(), pos, has_gauss, gauss],
              "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        states["cuda"] = torch.cuda.get_rng_state_all()
    return states


def set_rng_states(states: dict) -> None:
    import random

    import numpy as np

    random.setstate(states["python"])
    kind, key, pos, has_gauss, gauss = states["numpy"]
    np.random.set_state((kind, np.asarray(key, dtype=np.uint32), pos, has_gauss, gauss))
    torch.set_rng_state(states["torch"])
    if "cuda" in states and torch.cuda.is_available() and len(states["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(states["cuda"])


def make_recipe(config: RunConfig, class_weights, pretrained: str | None = None) -> SequenceRecipe:
    return SequenceRecipe(build_model(config, pretrained), config, class_weights)


def set_determinism(seed: int, threads: int | None = None) -> None:
    """Seeds everything (``lightning.seed_everything``) and fixes torch's thread count if asked."""
    pl.seed_everything(seed, workers=True, verbose=False)
    if threads:
        torch.set_num_threads(threads)


def atomic_checkpoint_io():
    """Lightning's ``TorchCheckpointIO`` whose every checkpoint (``last.ckpt``, ``best.ckpt``) is written under a
    temporary name in its folder and renamed into place (``benchmark.files.atomic.atomic_path``): a process
    killed while writing leaves the previous checkpoint whole (and a hidden temporary the next run removes)."""
    from lightning_fabric.plugins.io.torch_io import TorchCheckpointIO

    class AtomicCheckpointIO(TorchCheckpointIO):
        def save_checkpoint(self, checkpoint, path, storage_options=None) -> None:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            with atomic_path(path) as tmp:
                super().save_checkpoint(checkpoint, tmp, storage_options)

    return AtomicCheckpointIO()


def build_trainer(config: RunConfig, run_dir: Path | None, callbacks=(), progress: bool = True,
                  ddp_worker: dict | None = None, **overrides):
    """A Lightning Trainer for ``config``: max_steps, last / best checkpoints under ``run_dir/checkpoints``,
    deterministic algorithms (warn-only: some CUDA kernels have none), no Lightning logger (MLflow is
    driven by ``benchmark.tracking``). ``progress``: Lightning's bar on a terminal, plain lines in a log
    (``benchmark.train.progress``). The data module shards its own batches (``use_distributed_sampler`` off).

    Checkpoints are written atomically (:func:`atomic_checkpoint_io`).

    ``devices`` / ``strategy``: "auto" is one device; a DDP strategy is ``benchmark.train.ddp``'s (rank zero
    starts the workers when it first fits, each joining ``ddp_worker``: the run's id and folder, dataset,
    tracking URI, checkpoint to resume from and ``overrides``), with its signal callbacks first and last."""
    from pytorch_lightning.callbacks import ModelCheckpoint

    bar, progress_cbs = progress_callbacks(progress)
    cbs = [*progress_cbs, *callbacks]
    strategy = "auto"
    if config.strategy != "auto":
        from benchmark.train import ddp

        strategy = ddp.make_strategy(config, ddp_worker)
        strategy.checkpoint_io = atomic_checkpoint_io()
        first, last = ddp.signal_callbacks()  # around stop_on_signal: every process stops on rank zero's signal
        cbs = [first, *cbs, last]
    if run_dir is not None:
        ckpt_dir = Path(run_dir) / "checkpoints"
        cbs.append(ModelCheckpoint(dirpath=ckpt_dir, filename="last", every_n_train_steps=config.checkpoint_every_n_steps,
                                   save_top_k=1, monitor=None, enable_version_counter=False, save_on_train_epoch_end=False))
        if config.model_selection:  # else the run tests its last weights (the paper's protocol)
            cbs.append(ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor="val/exact", mode="max",
                                       save_top_k=1, save_weights_only=True, enable_version_counter=False))
        if validates(config):
            cbs.append(ValidationRecord(Path(run_dir) / "validation"))
    kwargs = {
        "max_steps": config.max_steps, "max_epochs": -1, "accelerator": config.accelerator,
        "devices": config.devices, "strategy": strategy, "precision": config.precision, "deterministic": "warn",
        "logger": False, "callbacks": cbs, "enable_checkpointing": run_dir is not None, "enable_progress_bar": bar,
        "enable_model_summary": False, "num_sanity_val_steps": 0, "gradient_clip_val": config.gradient_clip,
        "default_root_dir": str(run_dir) if run_dir else None, "use_distributed_sampler": False,
        "limit_val_batches": None if validates(config) else 0,
    }
    if config.val_every_n_steps and validates(config):  # every N optimiser steps, across epochs
        kwargs.update(check_val_every_n_epoch=None, val_check_interval=config.val_every_n_steps)
    else:
        kwargs["check_val_every_n_epoch"] = config.val_every_n_epochs
    if strategy == "auto":
        kwargs["plugins"] = [atomic_checkpoint_io()]
    kwargs.update(overrides)
    return pl.Trainer(**kwargs)


class ValidationRecord(pl.Callback):
    """After every validation, ``<folder>/step<N>.npz`` with the per-push arrays ``pred`` (the protocol's
    decoding), ``pred_no_tta`` (without the mirror average; the same as ``pred`` without ``eval_mirror``) and
    ``labels``, in validation-table order (rank zero writes; atomically)."""

    def __init__(self, folder):
        self.folder = Path(folder)

    def on_validation_end(self, trainer, pl_module) -> None:
        last = getattr(pl_module, "last_validation", None)
        if trainer.sanity_checking or not last or not trainer.is_global_zero:
            return
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"step{int(trainer.global_step):06d}.npz"
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **{k: np.asarray(v, dtype=np.int8) for k, v in last.items()})


def validates(config: RunConfig) -> bool:
    """Whether a run validates: to select its checkpoint (``model_selection``), or to record validation on a
    fixed schedule (``val_every_n_steps``; not when the validation split is trained on)."""
    return bool(config.model_selection or (config.val_every_n_steps and "val" not in config.train_splits))


def read_weights_only(path, prefix: str = "", hint: str = ""):
    """``torch.load(path, weights_only=True)``: tensors and plain data only, so a file that carries code is refused
    before any of it runs (an explicit True, which TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD cannot override). Anything
    unreadable is a CheckpointError ``{prefix}{path}: not a readable weights-only checkpoint (...){hint}``."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - whatever the file is, it is not a checkpoint we can read
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{prefix}{path}: not a readable weights-only checkpoint ({first[:200]}){hint}") from None


def load_checkpoint(path) -> tuple[torch.nn.Module, RunConfig]:
    """A checkpoint written by ``forscene-bench run`` -> (model in eval mode on CPU, its config).

    Loaded with ``torch.load(weights_only=True)``: tensors and plain data only (the run config is stored as a
    dict of plain values), so a file that carries code is refused before any of it runs."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    ckpt = read_weights_only(path)
    hp = ckpt.get("hyper_parameters", {}) if isinstance(ckpt, dict) else {}
    if "config" not in hp or "state_dict" not in ckpt:
        raise CheckpointError(f"{path}: not a checkpoint written by `forscene-bench run` (no config in it)")
    config = RunConfig.from_dict(hp["config"], f"{path}: config")
    model = build_model(config, pretrained="none")  # the weights come from the checkpoint
    prefix = "ema.module." if config.ema_decay > 0 else "model."  # a weight-averaged run is tested on its average
    state = {k[len(prefix):]: v for k, v in ckpt["state_dict"].items() if k.startswith(prefix)}
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit model {config.model!r} ({e})") from None
    return model.eval(), config


def load_predictor(path):
    """What ``forscene-bench predict --checkpoint PATH`` runs: (an object with ``predict(model batch) -> (B, 6)``
    int64, the run config of its network's inputs).

    ``PATH`` a checkpoint file: :func:`load_checkpoint`. ``PATH`` a run's ``model/`` folder (or the run folder)
    of a rule whose class can ``load`` it (the nearest neighbour: its index and feature network); a rule that
    reads only the push table has nothing to predict one image with."""
    import json

    path = Path(path)
    if not path.is_dir():
        return load_checkpoint(path)
    folder = path / "model" if (path / "model").is_dir() else path
    state = folder / "rule_state.json"
    try:
        name = json.loads(state.read_text())["model"]
    except (OSError, ValueError, KeyError, TypeError):
        raise CheckpointError(f"{path}: a folder without a readable {state.name} (want a checkpoint file, or the "
                              "model/ folder of a nearest-neighbour run)") from None
    factory = model_entry(name).factory
    if not hasattr(factory, "load"):
        raise CheckpointError(f"{path}: a run of {name!r}, a rule that reads only the push table; `predict` takes a "
                              "network checkpoint or a nearest-neighbour run's model/ folder")
    return factory.load(folder)
