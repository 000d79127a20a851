"""Training recipes: the run config and its profiles, and the LightningModule of the paper's recipe.

A run is described by one :class:`RunConfig`, resolved in this order (later wins), and saved with the run
(MLflow params, ``config.yaml`` artifact, every checkpoint's hyper-parameters):

1. the dataclass defaults below;
2. the profile YAML (``configs/<profile>.yaml``, or a path): its ``defaults:`` mapping, then each entry of its
   ``models:`` mapping whose key (a glob such as ``"resnet*"``) matches the model name, in file order;
3. command-line options (``--seed``, ``--max-steps``, ``--pretrained``, ``--data``) and ``--set KEY=VALUE``
   overrides (VALUE read as YAML; ``model_kwargs.hidden=32`` sets one model argument).

Profiles shipped: ``quick`` (the default; a few CPU minutes at a reduced input size, narrow fc6 / fc7, from
scratch) and ``paper`` (the paper's section 5 recipe, for a GPU: 227 px AlexNet / 224 px ResNet input,
batch 128 / 96, 15k / 35k iterations, SGD with the learning rate going from 1e-2 to 1e-4, ImageNet init).

The recipe (:class:`SequenceRecipe`, "system apart from model"): the model is any registered network with
``forward(batch) -> (B, 6, 18)`` logits; the loss is the paper's E(V, O) = -1/T sum_t q_t(v_t) log o_t[v_t]
over the 6 stop-padded steps, averaged over the batch, with q_t from :func:`benchmark.inputs.class_weights`;
SGD (momentum, weight decay) with a learning rate decaying geometrically, step by step, from ``lr`` to
``lr_final`` at ``max_steps``; greedy decoding cut at the first stop for validation and test.
"""

from __future__ import annotations

import fnmatch
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import pytorch_lightning as pl
import torch
import torch.nn.functional as F

from baselines.towers import ALEXNET_FC_WIDTH  # fc6 / fc7 width of a (pretrained) AlexNet

from .cli_errors import CheckpointError, ConfigError

PROFILES_DIR = Path(__file__).resolve().parent.parent / "configs"  # the repository's configs/ folder
DEFAULT_PROFILE = "quick"


@dataclass
class RunConfig:
    # -- what
    profile: str = DEFAULT_PROFILE  # the profile this config was resolved from (name or YAML path)
    model: str = "resnet_depth"  # a registered model name (`forscene-bench models`)
    model_kwargs: dict = field(default_factory=dict)  # extra arguments of the model factory
    pretrained: str = "none"  # image / force tower init: "none" | "imagenet" | path to a state dict
    data: str | None = None  # dataset folder; None: the default dataset (built on first use)
    default_scenes: int = 200  # scenes of the default procedural dataset when it is built on first use
    seed: int = 0  # seeds python, numpy, torch and the loader's shuffling (lightning.seed_everything)
    # -- inputs
    input_size: Any = 64  # model input, px: an int (square) or [H, W]
    batch_size: int = 64  # training batch
    eval_batch_size: int = 256  # validation / test batch
    num_workers: int = 0  # data loader processes (0: in process; the cache makes loading cheap)
    force_sigma_min_px: float = 0.0  # force blob sigma at least this many input px (0: REFERENCE's 5 source px)
    hflip: bool = False  # mirror augmentation of training pushes (image, box, point, azimuth, labels)
    # -- optimisation
    max_steps: int = 600  # optimiser steps (the paper's iterations)
    optimizer: str = "sgd"  # "sgd" (momentum) | "adamw"
    lr: float = 1e-2  # learning rate at step 0
    lr_final: float = 1e-4  # learning rate at max_steps (geometric decay per step)
    momentum: float = 0.9  # SGD momentum (adamw: beta1)
    weight_decay: float = 5e-4  # L2 penalty (SGD) / decoupled decay (adamw)
    gradient_clip: float | None = None  # clip the gradient norm at this value (None: no clipping)
    class_weight_power: float = 1.0  # q_t = (1 / frequency) ** power; 1 is the paper's inverse frequency
    # -- schedule of evaluation and checkpoints
    val_every_n_epochs: int = 1  # validate (and keep the best checkpoint by val exact) every N epochs
    checkpoint_every_n_steps: int = 50  # write last.ckpt every N steps (what --resume continues from)
    # -- execution
    precision: str = "32-true"  # Lightning precision ("bf16-mixed", "16-mixed" on a GPU)
    channels_last: bool = False  # NHWC memory format (faster convolutions on recent GPUs)
    accelerator: str = "auto"  # Lightning accelerator ("cpu", "gpu", "auto")
    threads: int | None = None  # torch intra-op threads; None: torch's default (one per core)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict, source: str = "config") -> "RunConfig":
        config = cls()
        apply_mapping(config, values, source)
        return config

    @property
    def size(self) -> tuple[int, int]:
        from .inputs import as_size

        return as_size(self.input_size)


_FIELDS = {f.name: f for f in fields(RunConfig)}


def _coerce(key: str, value, source: str):
    """``value`` checked against the field's default type (ints accepted for floats)."""
    default = getattr(RunConfig(), key)
    if key == "input_size":
        ok = isinstance(value, int) or (isinstance(value, (list, tuple)) and len(value) == 2
                                         and all(isinstance(v, int) for v in value))
        if not ok or (isinstance(value, int) and value < 1):
            raise ConfigError(f"{source}: input_size must be a positive int or [H, W], got {value!r}")
        return list(value) if isinstance(value, (list, tuple)) else value
    if value is None:
        if key in ("data", "gradient_clip", "threads"):
            return None
        raise ConfigError(f"{source}: {key} may not be null")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {key} must be true or false, got {value!r}")
    elif isinstance(default, int) or key == "threads":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {key} must be an integer, got {value!r}")
    elif isinstance(default, float) or key == "gradient_clip":
        if isinstance(value, str):  # YAML 1.1 reads "1e-3" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
        value = float(value)
    elif isinstance(default, dict):
        if not isinstance(value, dict):
            raise ConfigError(f"{source}: {key} must be a mapping, got {value!r}")
    elif not isinstance(value, str):
        value = str(value)
    return value


def apply_mapping(config: RunConfig, values: dict, source: str) -> RunConfig:
    """Set ``config``'s fields from ``values`` (model_kwargs merge); ConfigError names an unknown key."""
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: expected a mapping of config keys, got {type(values).__name__}")
    for key, value in values.items():
        if key not in _FIELDS:
            raise ConfigError(f"{source}: unknown config key {key!r}; known keys: {', '.join(_FIELDS)}")
        value = _coerce(key, value, source)
        if key == "model_kwargs":
            value = {**config.model_kwargs, **value}
        setattr(config, key, value)
    return config


def profile_path(profile: str) -> Path:
    """A profile name (``quick``, ``paper``) or a YAML path -> the file; ConfigError lists the known ones."""
    path = Path(profile)
    if path.suffix in (".yaml", ".yml") or path.is_file():
        if not path.is_file():
            raise ConfigError(f"{path}: profile file not found")
        return path
    for folder in (Path.cwd() / "configs", PROFILES_DIR):
        candidate = folder / f"{profile}.yaml"
        if candidate.is_file():
            return candidate
    known = sorted(p.stem for p in PROFILES_DIR.glob("*.yaml")) if PROFILES_DIR.is_dir() else []
    raise ConfigError(f"unknown profile {profile!r}; known profiles: {', '.join(known) or 'none found'} "
                      f"(in {PROFILES_DIR}), or pass a YAML file")


def parse_override(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` (VALUE as YAML) -> (key, value); ``model_kwargs.NAME=VALUE`` -> ("model_kwargs", {...})."""
    import yaml

    if "=" not in text:
        raise ConfigError(f"--set: expected KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as e:
        raise ConfigError(f"--set {key}: value {raw!r} is not valid YAML ({e})") from None
    if key.startswith("model_kwargs."):
        return "model_kwargs", {key.split(".", 1)[1]: value}
    return key, value


def resolve_config(model: str, profile: str = DEFAULT_PROFILE, overrides: dict | None = None,
                   sets: list[str] | tuple[str, ...] = ()) -> RunConfig:
    """The run config of ``model`` under ``profile``, then ``overrides`` (CLI options), then ``sets``."""
    import yaml

    path = profile_path(profile)
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"{path}: unreadable profile ({e})") from None
    if not isinstance(doc, dict) or not set(doc) <= {"description", "defaults", "models"}:
        raise ConfigError(f"{path}: a profile has the top-level keys description, defaults, models; "
                          f"got {sorted(doc) if isinstance(doc, dict) else type(doc).__name__}")
    config = RunConfig(profile=profile, model=model)
    apply_mapping(config, doc.get("defaults") or {}, f"{path}: defaults")
    for pattern, values in (doc.get("models") or {}).items():
        if fnmatch.fnmatchcase(model, str(pattern)):
            apply_mapping(config, values or {}, f"{path}: models.{pattern}")
    apply_mapping(config, {k: v for k, v in (overrides or {}).items() if v is not None}, "command line")
    for text in sets:
        key, value = parse_override(text)
        apply_mapping(config, {key: value}, f"--set {text}")
    config.profile, config.model = profile, model
    if str(config.pretrained).lower() != "none" and config.model_kwargs.get("fc_width", ALEXNET_FC_WIDTH) != ALEXNET_FC_WIDTH:
        config.model_kwargs.pop("fc_width")  # pretrained towers keep their 4096-wide fc6 / fc7
    check_config(config)
    return config


def check_config(config: RunConfig) -> None:
    if config.max_steps < 1:
        raise ConfigError(f"max_steps must be >= 1, got {config.max_steps}")
    if config.batch_size < 1 or config.eval_batch_size < 1:
        raise ConfigError("batch_size and eval_batch_size must be >= 1")
    if config.optimizer not in ("sgd", "adamw"):
        raise ConfigError(f"optimizer must be 'sgd' or 'adamw', got {config.optimizer!r}")
    if not (config.lr > 0 and config.lr_final > 0):
        raise ConfigError("lr and lr_final must be positive")
    if config.val_every_n_epochs < 1 or config.checkpoint_every_n_steps < 1:
        raise ConfigError("val_every_n_epochs and checkpoint_every_n_steps must be >= 1")


def config_yaml(config: RunConfig) -> str:
    import yaml

    return yaml.safe_dump(config.to_dict(), sort_keys=False)


def flat_params(config: RunConfig) -> dict[str, str]:
    """The config as flat MLflow params: ``model_kwargs.hidden`` etc., values as strings."""
    out: dict[str, str] = {}
    for key, value in config.to_dict().items():
        if isinstance(value, dict):
            for k, v in sorted(value.items()):
                out[f"{key}.{k}"] = str(v)
            if not value:
                out[key] = "{}"
        else:
            out[key] = str(value)
    return out


# ------------------------------------------------------------------------------------------ the model


def needs_depth(model_name: str) -> bool:
    """Whether the registered model reads the depth channel (its input contract)."""
    import baselines  # noqa: F401  (importing the zoo registers the models)
    from baselines.registry import model_info

    return "depth" in model_info(model_name)["input_contract"]["inputs"]


def build_model(config: RunConfig, pretrained: str | None = None):
    """The registered network of ``config`` (``pretrained`` overrides ``config.pretrained``, e.g. "none" when
    the weights come from a checkpoint anyway)."""
    import baselines  # noqa: F401  (importing the zoo registers the models)
    from baselines.registry import create_model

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


def predict_labels(logits: torch.Tensor) -> torch.Tensor:
    """Greedy decoding: argmax per step, every step after the first stop is stop. (B, T) int64."""
    from baselines.registry import terminate_at_stop

    return terminate_at_stop(logits.argmax(dim=-1))


class SequenceRecipe(pl.LightningModule):
    """The paper's recipe around any registered model: weighted cross entropy, SGD, greedy decoding."""

    def __init__(self, model: torch.nn.Module, config: RunConfig, class_weights):
        super().__init__()
        self.model = model
        self.config = config
        class_weights = torch.as_tensor(class_weights, dtype=torch.float32)  # (T, C) q_t
        self.save_hyperparameters({"config": config.to_dict()})  # in every checkpoint: rebuilds the model
        self.register_buffer("class_weights", class_weights)
        self._outputs: dict[str, list] = {"val": [], "test": []}
        self.test_rows: torch.Tensor | None = None  # (N,) rows of the test split, after a test run
        self.test_predictions: torch.Tensor | None = None  # (N, 6)
        self.val_metrics: dict[str, float] = {}
        if config.channels_last:
            self.model = self.model.to(memory_format=torch.channels_last)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        if self.config.channels_last:
            batch = {k: (v.contiguous(memory_format=torch.channels_last) if v.ndim == 4 else v)
                     for k, v in batch.items()}
        return self.model(batch)  # (B, T, C) logits

    def training_step(self, batch, batch_idx):
        loss = weighted_sequence_loss(self(batch), batch["labels"], self.class_weights)
        self.log("train/loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=len(batch["labels"]))
        return loss

    def _eval_step(self, batch, stage: str) -> None:
        logits = self(batch)
        loss = weighted_sequence_loss(logits, batch["labels"], self.class_weights)
        self.log(f"{stage}/loss", loss, on_step=False, on_epoch=True, batch_size=len(batch["labels"]))
        self._outputs[stage].append((batch["row"].cpu(), predict_labels(logits).cpu(), batch["labels"].cpu()))

    def validation_step(self, batch, batch_idx):
        self._eval_step(batch, "val")

    def test_step(self, batch, batch_idx):
        self._eval_step(batch, "test")

    def _gather(self, stage: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        rows, preds, labels = (torch.cat(x) for x in zip(*self._outputs[stage]))
        self._outputs[stage] = []
        return rows, preds, labels

    def on_validation_epoch_end(self) -> None:
        if not self._outputs["val"]:
            return
        from .evaluate import evaluate

        _, preds, labels = self._gather("val")
        m = evaluate(labels.numpy(), preds.numpy(), n_boot=1)
        self.val_metrics = {f"val/{k}": float(m[k]) for k in ("exact", "exact_moving", "knear_1", "edit_1")}
        self.log_dict(self.val_metrics, prog_bar=False)

    def on_test_epoch_end(self) -> None:
        if self._outputs["test"]:
            self.test_rows, self.test_predictions, _ = self._gather("test")

    def configure_optimizers(self):
        c = self.config
        if c.optimizer == "sgd":
            opt = torch.optim.SGD(self.parameters(), lr=c.lr, momentum=c.momentum, weight_decay=c.weight_decay)
        else:
            opt = torch.optim.AdamW(self.parameters(), lr=c.lr, betas=(c.momentum, 0.999), weight_decay=c.weight_decay)
        ratio, steps = c.lr_final / c.lr, max(1, c.max_steps)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: ratio ** (min(s, steps) / steps))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step", "frequency": 1}}


def make_recipe(config: RunConfig, class_weights, pretrained: str | None = None) -> SequenceRecipe:
    return SequenceRecipe(build_model(config, pretrained), config, class_weights)


def set_determinism(seed: int, threads: int | None = None) -> None:
    """Seeds everything (``lightning.seed_everything``) and fixes torch's thread count if asked."""
    pl.seed_everything(seed, workers=True, verbose=False)
    if threads:
        torch.set_num_threads(threads)


def build_trainer(config: RunConfig, run_dir: Path | None, callbacks=(), progress: bool = True, **overrides):
    """A Lightning Trainer for ``config``: max_steps, last / best checkpoints under ``run_dir/checkpoints``,
    deterministic algorithms (warn-only: some CUDA kernels have none), no Lightning logger (MLflow is
    driven by ``benchmark.tracking``)."""
    from pytorch_lightning.callbacks import ModelCheckpoint

    cbs = list(callbacks)
    if run_dir is not None:
        ckpt_dir = Path(run_dir) / "checkpoints"
        cbs.append(ModelCheckpoint(dirpath=ckpt_dir, filename="last", every_n_train_steps=config.checkpoint_every_n_steps,
                                   save_top_k=1, monitor=None, enable_version_counter=False, save_on_train_epoch_end=False))
        cbs.append(ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor="val/exact", mode="max", save_top_k=1,
                                   save_weights_only=True, enable_version_counter=False))
    kwargs = dict(
        max_steps=config.max_steps, max_epochs=-1, accelerator=config.accelerator, devices=1,
        precision=config.precision, deterministic="warn", logger=False, callbacks=cbs,
        enable_checkpointing=run_dir is not None, enable_progress_bar=progress, enable_model_summary=False,
        check_val_every_n_epoch=config.val_every_n_epochs, num_sanity_val_steps=0,
        gradient_clip_val=config.gradient_clip, default_root_dir=str(run_dir) if run_dir else None,
    )
    kwargs.update(overrides)
    return pl.Trainer(**kwargs)


def load_checkpoint(path) -> tuple[torch.nn.Module, RunConfig]:
    """A checkpoint written by ``forscene-bench run`` -> (model in eval mode on CPU, its config)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)  # our own files: Lightning pickles
    except Exception as e:
        raise CheckpointError(f"{path}: not a readable checkpoint ({e})") from None
    hp = ckpt.get("hyper_parameters", {}) if isinstance(ckpt, dict) else {}
    if "config" not in hp or "state_dict" not in ckpt:
        raise CheckpointError(f"{path}: not a checkpoint written by `forscene-bench run` (no config in it)")
    config = RunConfig.from_dict(hp["config"], f"{path}: config")
    model = build_model(config, pretrained="none")  # the weights come from the checkpoint
    state = {k[len("model."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("model.")}
    try:
        model.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit model {config.model!r} ({e})") from None
    return model.eval(), config
