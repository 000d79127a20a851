"""The depth run's config and its two profiles (``forscene-bench depth train --profile quick|paper``).

Resolved as a run config is (``benchmark.train.config``): the dataclass defaults, then the profile
(:data:`PROFILES`, kept here rather than in ``configs/``, whose files are the CNN-RNN runs' profiles), then the
command-line options (``--seed``, ``--max-steps``, ``--pretrained``, ``--data``), then ``--set KEY=VALUE``.
Values are read as a run config's are: ``--set`` through ``benchmark.train.config.parse_override``, and every
key the two configs share (:data:`SHARED_KEYS`: ``lr``, ``threads``, ``input_size`` ...) coerced by the run
config's own rule; only the four depth-only numbers (:data:`OWN_NUMBERS`) are checked here.
The flat form (:meth:`DepthConfig.to_dict`) is what the MLflow run's params and ``config.yaml`` hold, and what
the checkpoint stores.

* ``quick`` (the default): a few CPU minutes on the default dataset's ~120 training images at the input
  cache's 64 x 64, from scratch, 300 AdamW steps of 16 images.
* ``paper``: for a GPU, at the paper profile's 224 px ResNet input, the encoder from ImageNet
  (``--pretrained PATH`` offline). The paper itself did not train a depth model: it used Eigen et al.'s
  public one (trained on part of SUN RGB-D); these settings are ours.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields

from benchmark.errors import ConfigError
from benchmark.inputs.config import as_size
from benchmark.train.config import (
    ACCELERATORS,
    PRECISIONS,
    coerce_value,
    parse_override,
)
from benchmark.train.config import KEYS as RUN_KEYS

DEFAULT_PROFILE = "quick"


@dataclass
class DepthConfig:
    profile: str = DEFAULT_PROFILE  # the profile this config was resolved from
    data: str | None = None  # dataset folder (None: the default dataset data/forscene-procedural)
    seed: int = 0  # seeds python, numpy, torch, the per-epoch shuffle and the mirror coin flips
    input_size: int | list = 64  # network input, px (int: square, or [H, W]); images read from the input cache
    batch_size: int = 16  # training images per step
    eval_batch_size: int = 64  # images per prediction batch (validation, test, the predicted-depth cache)
    max_steps: int = 300  # optimiser steps
    lr: float = 1e-3  # AdamW learning rate at step 0
    lr_final: float = 1e-4  # at max_steps (geometric decay per step)
    weight_decay: float = 1e-4  # AdamW decoupled weight decay
    si_lambda: float = 0.5  # lambda of Eigen et al.'s scale-invariant loss (their training value; 1: fully invariant)
    hflip: bool = True  # mirror a random half of each training batch (image and depth together)
    decoder_width: int = 64  # decoder channels: width * (4, 2, 1, 1) from the deepest stage up
    pretrained: str = "none"  # encoder init: "none" | "imagenet" | path to a torchvision resnet18 state dict
    val_every_n_epochs: int = 5  # validation loss and metrics on the val images every N epochs
    log_every_n_steps: int = 10  # the training loss curve: one MLflow point per N steps (their mean)
    figure_images: int = 6  # test images in the image / true / predicted figure
    accelerator: str = "auto"  # Lightning accelerator ("cpu", "gpu", "auto")
    precision: str = "32-true"  # Lightning precision
    threads: int | None = None  # torch intra-op threads; None: torch's default
    verify: bool = True  # verify the dataset's files against its checksum first

    def to_dict(self) -> dict:
        return {f.name: copy.deepcopy(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, values: dict, source: str = "depth config") -> DepthConfig:
        return apply_mapping(cls(), values, source)

    @property
    def size(self) -> tuple[int, int]:
        return as_size(self.input_size)


PROFILES: dict[str, dict] = {
    "quick": {},  # the dataclass defaults
    "paper": {"input_size": 224, "batch_size": 32, "eval_batch_size": 64, "max_steps": 10000, "lr": 1e-4,
              "lr_final": 1e-5, "pretrained": "imagenet", "val_every_n_epochs": 10, "log_every_n_steps": 50},
}
_DEFAULTS = DepthConfig().to_dict()
# keys a run config has too, with the same meaning and type: coerced by benchmark.train.config's own rule, so
# `--set lr=1e-3`, `threads=null` or `input_size=[64, 96]` read the same in `depth train` as in `run`
SHARED_KEYS = tuple(k for k in _DEFAULTS if k in RUN_KEYS)
# the depth run's own keys, all numbers, and their type (every DepthConfig key is in one of the two; tested)
OWN_NUMBERS = {"si_lambda": float, "decoder_width": int, "log_every_n_steps": int, "figure_images": int}


def _coerce(key: str, value, source: str):
    """``value`` checked against the key's type: a shared key by the run config's rule (train.config's
    ``coerce_value``), a depth-only key as an int or a float (ints accepted for floats; YAML 1.1's "1e-3" string too)."""
    if key in SHARED_KEYS:
        return coerce_value(key, value, source)
    kind = OWN_NUMBERS[key]
    if kind is float and isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            pass
    ok = not isinstance(value, bool) and isinstance(value, (int, float) if kind is float else int)
    if not ok or (kind is float and not math.isfinite(value)):
        raise ConfigError(f"{source}: {key} must be {'a number' if kind is float else 'an integer'}, got {value!r}")
    return kind(value)


def apply_mapping(config: DepthConfig, values: dict, source: str) -> DepthConfig:
    """Set ``config``'s fields from ``values``; ConfigError names an unknown key (train.config's
    ``apply_mapping`` knows only the run config's keys)."""
    if not isinstance(values, dict):
        raise ConfigError(f"{source}: expected a mapping of depth config keys, got {type(values).__name__}")
    for key, value in values.items():
        if key not in _DEFAULTS:
            raise ConfigError(f"{source}: unknown depth config key {key!r}; known keys: {', '.join(_DEFAULTS)}")
        setattr(config, key, _coerce(key, value, source))
    return config


def check_depth_config(config: DepthConfig) -> None:
    """ConfigError naming the key for a value out of range (before any run or cache is made)."""
    for key in ("batch_size", "eval_batch_size", "max_steps", "decoder_width", "val_every_n_epochs",
                "log_every_n_steps"):
        if getattr(config, key) < 1:
            raise ConfigError(f"{key} must be >= 1, got {getattr(config, key)}")
    if config.figure_images < 0:
        raise ConfigError(f"figure_images must be >= 0, got {config.figure_images}")
    if not (config.lr > 0 and config.lr_final > 0):
        raise ConfigError("lr and lr_final must be positive")
    if config.weight_decay < 0:
        raise ConfigError(f"weight_decay must be >= 0, got {config.weight_decay}")
    if not 0.0 <= config.si_lambda <= 1.0:
        raise ConfigError(f"si_lambda must be in [0, 1] (0: squared log error, 1: scale invariant), "
                          f"got {config.si_lambda}")
    if config.accelerator not in ACCELERATORS:
        raise ConfigError(f"accelerator must be one of {', '.join(ACCELERATORS)}; got {config.accelerator!r}")
    if str(config.precision) not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}; got {config.precision!r}")
    if config.threads is not None and config.threads < 1:
        raise ConfigError(f"threads must be >= 1 or null, got {config.threads}")
    try:
        size = config.size
    except ValueError:  # a non-positive side: the run config's coercion lets [0, 64] through to as_size
        size = (0, 0)
    if min(size) < 32:
        raise ConfigError(f"input_size {config.input_size!r}: the ResNet-18 encoder needs at least 32 px")


def resolve_depth_config(profile: str = DEFAULT_PROFILE, overrides: dict | None = None,
                         sets: list[str] | tuple[str, ...] = ()) -> DepthConfig:
    """The depth config of ``profile`` (quick | paper), then ``overrides`` (CLI options, None skipped), then
    ``sets`` (``KEY=VALUE``, VALUE as YAML: train.config's ``parse_override``)."""
    if profile not in PROFILES:
        raise ConfigError(f"unknown depth profile {profile!r}; known: {', '.join(PROFILES)}")
    config = DepthConfig(profile=profile)
    apply_mapping(config, PROFILES[profile], f"depth profile {profile}")
    apply_mapping(config, {k: v for k, v in (overrides or {}).items() if v is not None}, "command line")
    for text in sets:
        key, value = parse_override(text)
        apply_mapping(config, {key: value}, f"--set {text}")
    config.profile = profile
    check_depth_config(config)
    return config
