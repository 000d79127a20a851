"""The run config and its profiles.

A run is described by one :class:`RunConfig`, which holds the data module's :class:`InputConfig` as its
``input`` field (as ``BuildConfig`` holds its physics, forces and labels configs). Its keys are flat:
``input_size``, ``batch_size``, ``seed`` ... name fields of ``input`` (``INPUT_KEYS``), the others its own; the
flat form (:meth:`RunConfig.to_dict`) is what is saved with the run (MLflow params, ``config.yaml`` artifact,
every checkpoint's hyper-parameters). It is resolved in this order (later wins):

1. the dataclass defaults below;
2. the profile YAML (``configs/<profile>.yaml``, or a path): its ``defaults:`` mapping, then each entry of its
   ``models:`` mapping whose key (a glob such as ``"resnet*"``) matches the model name, in file order;
3. command-line options (``--seed``, ``--max-steps``, ``--pretrained``, ``--data``) and ``--set KEY=VALUE``
   overrides (VALUE read as YAML; ``model_kwargs.hidden=32`` sets one model argument).

Profiles shipped: ``quick`` (the default; a few CPU minutes at a reduced input size, narrow fc6 / fc7, from
scratch) and ``paper`` (the paper's section 5 recipe, for a GPU: 227 px AlexNet / 224 px ResNet input,
batch 128 / 96, 15k / 35k iterations, SGD with the learning rate going from 1e-2 to 1e-4, ImageNet init).
"""

from __future__ import annotations

import copy
import fnmatch
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from benchmark.errors import ConfigError
from benchmark.eval.rules import rule_arguments
from benchmark.inputs.config import FLAT_KEYS, InputConfig, as_size
from benchmark.registry import INPUT_CHANNELS, model_entry

DEFAULT_PROFILE = "quick"


@dataclass
class RunConfig:
    # -- what
    profile: str = DEFAULT_PROFILE  # the profile this config was resolved from (name or YAML path)
    model: str = "resnet_depth"  # a registered model name (`forscene-bench models`)
    model_kwargs: dict = field(default_factory=dict)  # extra arguments of the model factory
    pretrained: str = "none"  # image / force tower init: "none" | "imagenet" | path to a state dict
    data: str | None = None  # dataset folder; None: the default dataset (built on first use)
    default_scenes: int = 960  # scenes of the default procedural dataset when built on first use (the standard preset)
    # -- inputs: the data module's own config; its flat keys (INPUT_KEYS, with their defaults here) are
    #    seed: seeds python, numpy, torch (lightning.seed_everything), the shuffle and the mirror coin flips;
    #    input_size: model input, px: an int (square) or [H, W]; batch_size: training batch; eval_batch_size:
    #    validation / test batch; num_workers: loader processes (0: in process; the cache makes loading cheap);
    #    force_sigma_min_px: force blob sigma at least this many input px (0: the 5 source px of
    #    docs/conventions.md, "Force image");
    #    hflip: mirror augmentation of training pushes (image, box, point, azimuth, labels);
    #    held_out: a category whose pushes leave training and validation (test keeps them; None: all seen);
    #    depth: what the _depth models read, "sensor" (the dataset's depth) | "predicted" (a depth run's,
    #    benchmark.depth.predicted; the paper profile's); depth_model: that depth run's id (None: the newest
    #    finished depth run on the same dataset, resolved when the run starts)
    input: InputConfig = field(default_factory=lambda: InputConfig(size=64, batch_size=64, eval_batch_size=256))
    # -- optimisation
    max_steps: int = 600  # optimiser steps (the paper's iterations)
    optimizer: str = "sgd"  # "sgd" (momentum) | "adamw"
    lr: float = 1e-2  # learning rate at step 0
    lr_final: float = 1e-4  # learning rate at max_steps (geometric decay per step)
    momentum: float = 0.9  # SGD momentum (adamw: beta1)
    weight_decay: float = 5e-4  # L2 penalty (SGD) / decoupled decay (adamw)
    fused_optimizer: bool = False  # the optimiser's fused kernel (torch's fused=True): the same update rule in one
    #    pass over the parameters (the ResNet-18 tower's AdamW step on the CPU: 52 -> 14 ms; whole training steps in
    #    configs/quick.yaml); rounding differs, so a run with it does not repeat a run without it step for step
    gradient_clip: float | None = None  # clip the gradient norm at this value (None: no clipping)
    class_weight_power: float = 1.0  # q_t = (1 / frequency) ** power; 1 is the paper's inverse frequency
    force_warmup_steps: int = 0  # before training: N steps teaching the force tower to read synthetic force
    #    images (benchmark.train.force_warmup; an init, no dataset labels); 0: none (the paper's recipe)
    ema_decay: float = 0.0  # > 0: validate, select and test an exponential moving average of the weights,
    #    updated after every optimiser step with this decay (0.995: about the last 200 steps); 0: the raw weights
    # -- schedule of evaluation and checkpoints
    model_selection: bool = True  # test the checkpoint of best val exact; false: the last weights
    val_every_n_epochs: int = 1  # validate (and keep the best checkpoint by val exact) every N epochs
    val_every_n_steps: int = 0  # > 0: validate every N optimiser steps instead (across epochs), also when
    #    model_selection is false (then the validations only record: benchmark.train.protocol); 0: by epochs, and
    #    no validation at all without model_selection. Off when train_splits holds val (nothing left to validate on)
    checkpoint_every_n_steps: int = 50  # write last.ckpt every N steps (what --resume continues from)
    # -- execution
    precision: str = "32-true"  # Lightning precision ("bf16-mixed", "16-mixed" on a GPU)
    channels_last: bool = False  # NHWC memory format (faster convolutions on recent GPUs)
    accelerator: str = "auto"  # Lightning accelerator ("cpu", "gpu", "auto")
    devices: int = 1  # processes, one per device (GPUs, or CPU processes); > 1 needs strategy=ddp (train.ddp)
    strategy: str = "auto"  # "auto" (one device) | "ddp" | "ddp_find_unused_parameters_true" (train.ddp.STRATEGIES)
    threads: int | None = None  # torch intra-op threads; None: torch's default (one per core)
    verify: bool = True  # verify the dataset's files against its checksum before use (--no-verify: skip)

    def to_dict(self) -> dict:
        """The flat form (``input_size``, ``batch_size`` ... beside the other keys), in ``KEYS`` order: what
        ``config.yaml``, checkpoints and MLflow params hold, and what :meth:`from_dict` reads back."""
        return {key: copy.deepcopy(getattr(self, key)) for key in KEYS}

    @classmethod
    def from_dict(cls, values: dict, source: str = "config") -> RunConfig:
        """A config from its flat form (``to_dict``); a nested ``input:`` mapping of InputConfig fields is
        accepted too."""
        config = cls()
        values = dict(values)
        nested = values.pop("input", None)
        if nested is not None:
            if not isinstance(nested, dict):
                raise ConfigError(f"{source}: input must be a mapping, got {nested!r}")
            by_field = {f: k for k, f in INPUT_KEYS.items()}
            unknown = sorted(set(nested) - set(by_field))
            if unknown:
                raise ConfigError(f"{source}: unknown input key(s) {unknown}; known: {', '.join(by_field)}")
            values = {**{by_field[f]: v for f, v in nested.items()}, **values}
        apply_mapping(config, values, source)
        return config

    @property
    def size(self) -> tuple[int, int]:
        return as_size(self.input.size)


def _input_property(name: str) -> property:
    def get(self):
        return getattr(self.input, name)

    def set_(self, value):
        setattr(self.input, name, value)

    return property(get, set_, doc=f"``input.{name}`` (the flat run-config key)")


INPUT_KEYS = {"seed": "seed", **FLAT_KEYS}  # flat run-config key -> InputConfig field
for _key, _name in INPUT_KEYS.items():
    setattr(RunConfig, _key, _input_property(_name))

_OWN = [f.name for f in fields(RunConfig) if f.name != "input"]
KEYS = [*_OWN[: _OWN.index("default_scenes") + 1], *INPUT_KEYS, *_OWN[_OWN.index("default_scenes") + 1:]]
_DEFAULTS = {k: getattr(RunConfig(), k) for k in KEYS}  # the type of each flat key's value


MAX_INPUT_PX = 4096  # a side of the model input: larger would not fit the input cache of any dataset in memory


def coerce_value(key: str, value, source: str):
    """``value`` of the flat run-config key ``key`` checked against the field's default type (ints accepted for
    floats); ConfigError naming ``source`` and the key otherwise. Shared with the depth config
    (``benchmark.depth.config``)."""
    default = _DEFAULTS[key]
    if key == "input_size":
        ok = isinstance(value, int) or (isinstance(value, (list, tuple)) and len(value) == 2
                                         and all(isinstance(v, int) for v in value))
        sides = [value] if isinstance(value, int) else list(value) if ok else []
        if not ok or any(isinstance(v, bool) or not 1 <= v <= MAX_INPUT_PX for v in sides):
            raise ConfigError(f"{source}: input_size must be an int or [H, W] of 1 to {MAX_INPUT_PX} px, got {value!r}")
        return list(value) if isinstance(value, (list, tuple)) else value
    if key in ("held_out", "depth_model") and isinstance(value, str) and value.strip().lower() in ("", "none"):
        value = None  # `--set held_out=none`: every category seen; `--set depth_model=none`: the newest depth run
    if value is None:
        if key in ("data", "gradient_clip", "threads", "held_out", "depth_model"):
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
    elif isinstance(default, list):  # train_splits
        from benchmark.data.format import SPLITS

        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, list) or not value or not all(v in SPLITS for v in value) \
                or len(set(value)) != len(value):
            raise ConfigError(f"{source}: {key} must be a list of distinct splits from {list(SPLITS)}, got {value!r}")
        value = list(value)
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
        if key not in _DEFAULTS:
            raise ConfigError(f"{source}: unknown config key {key!r}; known keys: {', '.join(KEYS)}")
        value = coerce_value(key, value, source)
        if key == "model_kwargs":
            value = {**config.model_kwargs, **value}
        setattr(config, key, value)
    return config


def profiles_dir() -> Path:
    """The shipped profiles: the repository's ``configs/``, installed as the package ``benchmark.profiles``."""
    from importlib.resources import files

    return Path(str(files("benchmark.profiles")))


def profile_path(profile: str) -> Path:
    """A profile name (``quick``, ``paper``) or a YAML path -> the file; ConfigError lists the known ones."""
    path = Path(profile)
    if path.suffix in (".yaml", ".yml") or path.is_file():
        if not path.is_file():
            raise ConfigError(f"{path}: profile file not found")
        return path
    folder = profiles_dir()
    candidate = folder / f"{profile}.yaml"
    if candidate.is_file():
        return candidate
    known = sorted(p.stem for p in folder.glob("*.yaml"))
    raise ConfigError(f"unknown profile {profile!r}; known profiles: {', '.join(known) or 'none found'} "
                      f"(in {folder}), or pass a YAML file")


def parse_override(text: str) -> tuple[str, object]:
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

    entry = model_entry(model)  # UnknownModelError names the known models
    config = RunConfig(profile=profile, model=model)
    apply_mapping(config, doc.get("defaults") or {}, f"{path}: defaults")
    for pattern, values in (doc.get("models") or {}).items():
        if fnmatch.fnmatchcase(model, str(pattern)):
            apply_mapping(config, values or {}, f"{path}: models.{pattern}")
    if entry.kind == "rule":  # a profile's model_kwargs are network knobs; a rule takes only --set model_kwargs.X
        config.model_kwargs = {}
    apply_mapping(config, {k: v for k, v in (overrides or {}).items() if v is not None}, "command line")
    for text in sets:
        key, value = parse_override(text)
        apply_mapping(config, {key: value}, f"--set {text}")
    config.profile, config.model = profile, model
    if str(config.pretrained).lower() != "none":
        for key, value in entry.pretrained_kwargs.items():  # e.g. a narrowed fc6 / fc7 back to 4096
            if key in config.model_kwargs:
                config.model_kwargs[key] = value
    check_config(config)
    if entry.kind == "rule":
        _check_rule_kwargs(entry, config.model_kwargs)
    else:
        check_network_input(entry, config)
    return config


def check_network_input(entry, config: RunConfig) -> None:
    """ConfigError naming ``input_size`` (or ``model_kwargs``) unless the network, built with the config's
    ``model_kwargs`` on torch's meta device (no memory, milliseconds), takes a batch of ``input_size``:
    AlexNet's pooling stack needs at least 63 px. A factory that cannot build on meta is not checked."""
    import torch

    h, w = config.size
    try:
        with torch.device("meta"):
            model = entry.factory(**config.model_kwargs)
    except TypeError as e:
        raise ConfigError(f"model {entry.name!r}: bad model_kwargs {config.model_kwargs} ({e})") from None
    except Exception:  # noqa: BLE001 - a factory that needs real tensors or files: checked when it runs
        return
    # every input a data-module batch carries (benchmark.inputs.batch.make_model_inputs makes the force image and
    # the force vector for every model): a switch in model_kwargs may make a model read one its contract omits
    batch = {"image": torch.zeros(2, entry.image_channels, h, w, device="meta"),
             "force_image": torch.zeros(2, INPUT_CHANNELS["force_image"], h, w, device="meta"),
             "force_vector": torch.zeros(2, INPUT_CHANNELS["force_vector"], device="meta")}
    try:
        with torch.no_grad():
            model.eval()(batch)
    except (RuntimeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ConfigError(f"input_size {config.input_size!r} ({h}x{w} px) is too small for model {entry.name!r} "
                          f"({first[:160]})") from None


def _check_rule_kwargs(entry, kwargs: dict) -> None:
    """ConfigError naming a keyword the rule's constructor does not take (before any run is created)."""
    import inspect

    try:
        inspect.signature(entry.factory).bind(**rule_arguments(entry.factory, 0, ".", kwargs))
    except TypeError as e:
        raise ConfigError(f"model {entry.name!r}: bad model_kwargs {kwargs} ({e})") from None


# Lightning's precision names (lightning_fabric.connector._PRECISION_INPUT_STR), and the accelerators we support
PRECISIONS = ("transformer-engine", "transformer-engine-float16", "16-true", "16-mixed", "bf16-true", "bf16-mixed",
              "32-true", "64-true", "64", "32", "16", "bf16")
ACCELERATORS = ("auto", "cpu", "gpu", "cuda", "mps")
STRATEGIES = ("auto", "ddp", "ddp_find_unused_parameters_true")  # auto: one device; the others: benchmark.train.ddp


def _check_devices(config: RunConfig) -> None:
    """ConfigError naming ``devices`` or ``strategy``: a positive count, a strategy we run, DDP for several
    devices, and no more GPUs than the machine has."""
    if config.devices < 1:
        raise ConfigError(f"devices must be >= 1 (processes, one per device), got {config.devices}")
    if config.strategy not in STRATEGIES:
        why = ""
        if str(config.strategy).startswith(("ddp_spawn", "ddp_fork", "ddp_notebook")):
            why = (" (spawned or forked DDP is not supported: `run` starts its own worker processes, "
                   "benchmark.train.ddp)")
        raise ConfigError(f"strategy must be one of {', '.join(STRATEGIES)}; got {config.strategy!r}{why}")
    if config.devices > 1 and config.strategy == "auto":
        raise ConfigError(f"devices={config.devices} needs a DDP strategy: set strategy=ddp (one process per device; "
                          "gloo on the CPU, NCCL on GPUs)")
    if config.devices > 1 and config.accelerator == "mps":
        raise ConfigError(f"devices={config.devices}: accelerator=mps has one device")
    if config.devices > 1 and config.accelerator in ("auto", "gpu", "cuda"):
        import torch

        if config.accelerator != "auto" or torch.cuda.is_available():
            count = torch.cuda.device_count()
            if config.devices > count:
                raise ConfigError(f"devices={config.devices}: this machine has {count} GPU(s) "
                                  "(use fewer devices, or accelerator=cpu for CPU processes)")


def check_config(config: RunConfig) -> None:
    """ConfigError naming the key and its value for anything out of range (before any run, folder or cache)."""
    if isinstance(config.seed, bool) or not isinstance(config.seed, int) or not 0 <= config.seed < 2 ** 32:
        raise ConfigError(f"seed must be an integer from 0 to 2**32 - 1, got {config.seed!r}")
    if str(config.precision) not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}; got {config.precision!r}")
    if config.accelerator not in ACCELERATORS:
        raise ConfigError(f"accelerator must be one of {', '.join(ACCELERATORS)}; got {config.accelerator!r}")
    if config.accelerator in ("gpu", "cuda", "mps"):
        import torch

        available = torch.backends.mps.is_available() if config.accelerator == "mps" else torch.cuda.is_available()
        if not available:
            raise ConfigError(f"accelerator={config.accelerator!r}: no such device on this machine "
                              "(use accelerator=auto or cpu)")
    _check_devices(config)
    if config.num_workers < 0:
        raise ConfigError(f"num_workers must be >= 0 (0: load in the training process), got {config.num_workers}")
    if not 0.0 <= config.momentum < 1.0:
        raise ConfigError(f"momentum must be in [0, 1) (SGD momentum / AdamW beta1), got {config.momentum}")
    if config.weight_decay < 0:
        raise ConfigError(f"weight_decay must be >= 0, got {config.weight_decay}")
    if config.gradient_clip is not None and not config.gradient_clip > 0:
        raise ConfigError(f"gradient_clip must be positive or null, got {config.gradient_clip}")
    if config.class_weight_power < 0:
        raise ConfigError(f"class_weight_power must be >= 0, got {config.class_weight_power}")
    if config.force_warmup_steps < 0:
        raise ConfigError(f"force_warmup_steps must be >= 0 (0: no warm-up), got {config.force_warmup_steps}")
    if not 0.0 <= config.ema_decay < 1.0:
        raise ConfigError(f"ema_decay must be in [0, 1) (0: no weight average), got {config.ema_decay}")
    if config.depth not in ("sensor", "predicted"):
        raise ConfigError(f"depth must be 'sensor' (the dataset's depth) or 'predicted' (a depth run's, see "
                          f"`forscene-bench depth train`), got {config.depth!r}")
    if config.force_sigma_min_px < 0:
        raise ConfigError(f"force_sigma_min_px must be >= 0, got {config.force_sigma_min_px}")
    if config.threads is not None and config.threads < 1:
        raise ConfigError(f"threads must be >= 1 or null (torch's default), got {config.threads}")
    if config.default_scenes < 1:
        raise ConfigError(f"default_scenes must be >= 1, got {config.default_scenes}")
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
    if config.val_every_n_steps < 0:
        raise ConfigError(f"val_every_n_steps must be >= 0 (0: validate by epochs), got {config.val_every_n_steps}")
    if "test" in config.train_splits:
        raise ConfigError("train_splits may not hold the test split")
    if config.model_selection and "val" in config.train_splits:
        raise ConfigError("train_splits holds val, so val cannot select the model: set model_selection=false "
                          "(the paper's protocol: train + val, a fixed number of iterations, the last weights)")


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


