"""The model registry (timm-style): registering a model is all it takes to appear in ``forscene-bench models``,
``forscene-bench run --model`` and the smoke tests parametrised over ``list_models()``.

    @register_model("alexnet", description="...", input_contract=("rgb", "mask", "force_image"))
    def alexnet(**kwargs) -> nn.Module: ...

    model = create_model("alexnet", hidden=32)   # kwargs go to the factory
    list_models()                                # sorted names
    model_info("alexnet")                        # description, input contract, parameter count

Models come from plugins: a package names its model modules under the entry-point group
``forscene_bench.models`` (this project's ``pyproject.toml`` names ``baselines``, the zoo), and the first
look-up (``list_models``, ``create_model``, ``model_info``) imports them. So the suite never imports its zoo by
name (``benchmark`` does not depend on ``baselines``; ``baselines`` depends on ``benchmark``), and an outside
method installed with such an entry point appears in ``forscene-bench models`` and ``run --model`` like ours.

The contract every registered model keeps (plain ``nn.Module``; loss, optimiser and metrics live elsewhere):

* ``forward(batch) -> logits (B, T, NUM_CLASSES)``, T = SEQUENCE_LENGTH, unrolled without teacher forcing;
* ``forward_features(batch) -> (B, D)``: the joint embedding (the paper's I);
* ``predict(batch) -> (B, T) int64`` labels, greedy, every position after the first stop is stop.

A network whose output is not sequence logits (the regression baseline: six 3-D velocities) defines
``output_loss(output, batch) -> scalar`` and ``decode_output(output) -> (B, T) int64``; the training recipe
then uses those in place of the cross entropy and the argmax (``benchmark.train.recipe.SequenceRecipe``), and
its ``forward`` returns that output instead of logits.

Rules (``register_rule``: the floors ``chance``, ``most_frequent``, ``force_direction``, ``force_lookup`` and
the ceiling ``physics_oracle``) are entries of kind ``"rule"``: a class ``cls(seed=..., **kwargs)`` with
``fit(train_table) -> self``, ``predict(table) -> (N, T) int64`` and ``state() -> dict`` (plain data, saved with
the run), working on the push table instead of tensors; ``forscene-bench run`` fits and tests them through the
same evaluator, MLflow logging and figures. A rule class with ``needs_data_dir = True`` also gets
``data_dir`` (the physics oracle reads the scenes).

``batch`` is a dict of tensors: ``"image"`` (B, C, H, W) float, the input contract's image inputs stacked in
the order of ``IMAGE_INPUTS`` (C = 4 for RGB + M, 5 for RGB + M + depth), and ``"force_image"`` (B, 3, H, W).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from benchmark.errors import UnknownModelError

INPUT_CHANNELS = {"rgb": 3, "mask": 1, "depth": 1, "force_image": 3,  # channels of each named input
                  "force_vector": 9}  # not an image: batch["force_vector"] (B, 9), see benchmark.inputs.batch
IMAGE_INPUTS = ("rgb", "mask", "depth")  # stacked in this order into batch["image"]


@dataclass(frozen=True)
class ModelEntry:
    name: str
    factory: Callable[..., Any]  # fn(**kwargs) -> nn.Module
    description: str
    inputs: tuple[str, ...]  # e.g. ("rgb", "mask", "force_image")
    tiny_kwargs: dict = field(default_factory=dict)  # kwargs for a fast tiny variant (smoke tests, dev runs)
    module: str = ""  # where the factory lives
    pretrained_kwargs: dict = field(default_factory=dict)  # kwargs a run config must hold with pretrained weights
    kind: str = "network"  # "network" (an nn.Module trained by the recipe) | "rule" (fitted on the push table)
    reads: str = ""  # a rule: what it looks at, in words

    @property
    def image_channels(self) -> int:
        return sum(INPUT_CHANNELS[k] for k in IMAGE_INPUTS if k in self.inputs)

    @property
    def force_channels(self) -> int:
        return INPUT_CHANNELS["force_image"] if "force_image" in self.inputs else 0

    def input_contract(self) -> dict:
        return {
            "inputs": list(self.inputs),
            "channels": {k: INPUT_CHANNELS[k] for k in self.inputs},
            "image_channels": self.image_channels,  # C of batch["image"]
            "force_image_channels": self.force_channels,  # C of batch["force_image"] (0: not used)
        }


_REGISTRY: dict[str, ModelEntry] = {}
_PARAM_COUNTS: dict[str, int] = {}  # name -> parameters at default kwargs, filled lazily


def register_model(
    name: str, *, description: str, input_contract: Sequence[str], tiny_kwargs: dict | None = None,
    pretrained_kwargs: dict | None = None,
) -> Callable:
    """Decorator enrolling ``fn(**kwargs) -> nn.Module`` under ``name``; returns ``fn`` unchanged.

    ``input_contract``: the inputs the model reads, names from ``INPUT_CHANNELS``. ``tiny_kwargs``: kwargs
    that build a small, fast variant of the same model (used by ``create_model(name, tiny=True)``).
    ``pretrained_kwargs``: kwargs that pretrained weights need (e.g. AlexNet's 4096-wide fc6 / fc7); a run
    config that asks for pretrained weights gets them in place of its own (``model_entry(name)``).
    """
    inputs = tuple(input_contract)
    bad = [k for k in inputs if k not in INPUT_CHANNELS]
    if bad:
        raise ValueError(f"model {name!r}: unknown inputs {bad}; known: {sorted(INPUT_CHANNELS)}")

    def decorator(fn: Callable) -> Callable:
        if name in _REGISTRY and _REGISTRY[name].factory.__qualname__ != fn.__qualname__:
            raise ValueError(f"model name {name!r} is already registered by {_REGISTRY[name].module}")
        _REGISTRY[name] = ModelEntry(name, fn, description, inputs, dict(tiny_kwargs or {}), fn.__module__,
                                     dict(pretrained_kwargs or {}))
        _PARAM_COUNTS.pop(name, None)
        return fn

    return decorator


def register_rule(name: str, cls: type, description: str, reads: str = "the push table") -> type:
    """Enrol a rule baseline (see the module docstring) under ``name``; returns ``cls`` unchanged.

    ``reads``: what the rule looks at, in words (``forscene-bench models`` prints it)."""
    if name in _REGISTRY and _REGISTRY[name].factory is not cls:
        raise ValueError(f"model name {name!r} is already registered by {_REGISTRY[name].module}")
    _REGISTRY[name] = ModelEntry(name, cls, description, (), {}, cls.__module__, {}, kind="rule", reads=reads)
    _PARAM_COUNTS[name] = 0
    return cls


PLUGIN_GROUP = "forscene_bench.models"  # entry-point group naming the modules that register models
_plugins_loaded = False


def load_plugins() -> None:
    """Import every module named in the ``forscene_bench.models`` entry-point group (once per process)."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    from importlib.metadata import entry_points

    for ep in entry_points(group=PLUGIN_GROUP):
        ep.load()


def _entry(name: str) -> ModelEntry:
    load_plugins()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownModelError(f"unknown model {name!r}; known models: {', '.join(list_models())}") from None


def model_entry(name: str) -> ModelEntry:
    """The registry entry of ``name`` (UnknownModelError lists the known names); builds nothing."""
    return _entry(name)


def any_registered() -> bool:
    """Whether this process has registered a model yet (its plugins imported, or one registered by hand); asks
    nothing of the plugins (``benchmark.train.model_table`` lists the zoo without importing it while this is
    False)."""
    return bool(_REGISTRY)


def list_models(kind: str | None = None) -> list[str]:
    """Registered model names, sorted; ``kind`` ("network" | "rule") keeps only that kind."""
    load_plugins()
    return sorted(n for n, e in _REGISTRY.items() if kind is None or e.kind == kind)


def create_model(name: str, *, tiny: bool = False, **kwargs):
    """Build the model ``name``; ``kwargs`` go to its factory (``tiny=True`` starts from its tiny kwargs)."""
    entry = _entry(name)
    return entry.factory(**({**entry.tiny_kwargs, **kwargs} if tiny else kwargs))


def count_parameters(model) -> int:
    return sum(p.numel() for p in model.parameters())


def _default_param_count(entry: ModelEntry) -> int:
    import torch

    try:  # on the meta device: no memory, no init cost (~120M parameters for two AlexNets)
        with torch.device("meta"):
            return count_parameters(entry.factory())
    except Exception:  # a factory that cannot build on meta (e.g. reads data): build it for real
        return count_parameters(entry.factory())


def model_info(name: str, count: bool = True) -> dict:
    """Description, input contract and parameter count (at default kwargs; computed once, then cached;
    ``count=False``: None unless cached)."""
    entry = _entry(name)
    if count and name not in _PARAM_COUNTS:
        _PARAM_COUNTS[name] = _default_param_count(entry)
    return {
        "name": name,
        "description": entry.description,
        "input_contract": entry.input_contract(),
        "num_params": _PARAM_COUNTS.get(name),
        "tiny_kwargs": dict(entry.tiny_kwargs),
        "module": entry.module,
        "kind": entry.kind,
        "reads": entry.reads,
    }


def example_batch(name: str, *, generator, batch_size: int = 2, size: tuple[int, int] = (64, 64)) -> dict:
    """A random batch matching ``name``'s input contract (smoke tests, dev runs): dict of CPU tensors."""
    import torch

    entry = _entry(name)
    h, w = size
    batch = {"image": torch.rand(batch_size, entry.image_channels, h, w, generator=generator)}
    if entry.force_channels:
        batch["force_image"] = torch.rand(batch_size, entry.force_channels, h, w, generator=generator)
    if "force_vector" in entry.inputs:
        batch["force_vector"] = torch.rand(batch_size, INPUT_CHANNELS["force_vector"], generator=generator) - 0.5
    return batch



