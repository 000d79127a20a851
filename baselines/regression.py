"""The paper's regression baseline (Mottaghi et al. 2016, "Baseline methods"): the CNN-RNN's two towers and its
feature vector I, with the RNN replaced by one fully connected layer from I to 18 numbers = six 3-D velocities.

    I     = [image_tower(x); force_tower(f)]        the same towers and knobs as ``baselines.cnn_rnn``
    v     = reshape(W I + b, (6, 3))                six centre-of-mass velocities, m/s, world frame

Targets (:func:`regression_targets`): the six sampled velocities stored with each push (the push table's
``velocities`` column), set to zero from the first stop label on; the paper: "if the length of the training
sequence is less than 6, we set their corresponding elements ... to zero".

Loss (:func:`regression_loss`): smooth L1 (``torch.nn.functional.smooth_l1_loss``) with
``beta = REGRESSION_BETA = 0.05`` m/s, the dataset's default stop speed, and reduction ``mean`` over the
batch, the 6 steps and the 3 components (every element counts once, the zeroed steps included: predicting
zero there is what makes the decoder say stop). Why 0.05: the loss is quadratic only for errors smaller than
the stop threshold, the resolution below which the label space cannot tell velocities apart, so near-zero
targets are approached smoothly instead of chattering around zero as a pure L1 does; above it the loss is
L1, robust to the heavy tail of fast (falling) objects. PyTorch's default ``beta = 1`` m/s would make it a
mean squared error for almost every push, dominated by the few fastest ones.

Decoding (:meth:`RegressionNet.predict`): each predicted velocity goes through the dataset's own quantiser
``benchmark.labels.directions.quantise`` (the numpy function itself, so the labels are the ones the dataset
builder would give those velocities: speed under ``stop_speed`` -> stop, else the direction of largest
cosine), then the sequence is cut at its first stop (``terminate``).

In a run (``forscene-bench run --model regression_alexnet``): the training recipe
(``benchmark.train.recipe.SequenceRecipe``) calls the model's :meth:`~RegressionNet.output_loss` instead of the
cross entropy and its :meth:`~RegressionNet.decode_output` instead of the argmax, for training, validation,
test and predict; the data module's batches carry ``velocities`` (B, 6, 3), mirrored with the labels under
``hflip`` (x -> -x). Registered: ``regression_alexnet`` and ``regression_resnet``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from baselines.towers import ALEXNET_FC_WIDTH, EXTRA_CHANNEL_STD, ForceTower, ImageTower, force_tower_init
from benchmark.labels.directions import (
    DEFAULT_STOP_SPEED,
    SEQUENCE_LENGTH,
    STOP,
    quantise,
    terminate,
)
from benchmark.registry import register_model

REGRESSION_BETA = DEFAULT_STOP_SPEED  # m/s: smooth-L1 switches from quadratic to linear at the stop speed


@dataclass
class RegressionConfig:
    image_tower: str = "alexnet"  # "alexnet" (fc7, 4096) | "resnet18" (pooled, 512)
    depth: bool = False  # image tower input RGB-M-D (5 channels) instead of RGB-M (4)
    steps: int = SEQUENCE_LENGTH  # predicted velocity steps (6): the head has 3 * steps outputs
    pretrained: str = "none"  # image tower init: "none" | "imagenet" | path to a torchvision state dict
    force_pretrained: str | None = None  # force tower (AlexNet) init; None: follow `pretrained` as CnnRnn does
    fc_width: int = ALEXNET_FC_WIDTH  # AlexNet fc6/fc7 width, both towers (4096; smaller only for fast tests)
    extra_channel_std: float = EXTRA_CHANNEL_STD  # N(0, std) init of the first conv's M / depth filters
    stop_speed: float = DEFAULT_STOP_SPEED  # m/s: decoding threshold of `predict` (the dataset's own)
    beta: float = REGRESSION_BETA  # m/s: smooth-L1 beta of `loss`

    @property
    def image_channels(self) -> int:
        return 5 if self.depth else 4

    def resolved_force_pretrained(self) -> str:
        """The force tower's init (``baselines.towers.force_tower_init``)."""
        return force_tower_init(self.image_tower, self.pretrained, self.force_pretrained)


class RegressionNet(nn.Module):
    """Towers -> I (B, D) -> one linear layer -> velocities (B, steps, 3) in m/s."""

    def __init__(self, config: RegressionConfig):
        super().__init__()
        self.config = config
        self.image_tower = ImageTower(
            config.image_tower, config.image_channels, config.pretrained, config.fc_width, config.extra_channel_std
        )
        self.force_tower = ForceTower(config.resolved_force_pretrained(), config.fc_width)
        self.feature_dim = self.image_tower.out_dim + self.force_tower.out_dim  # D: size of I
        self.head = nn.Linear(self.feature_dim, 3 * config.steps)  # I -> 18 numbers (PyTorch default init)

    def forward_features(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The joint embedding I: (B, D), D = image tower dim + force tower dim."""
        x, f = batch["image"], batch["force_image"]  # (B, 4|5, H, W), (B, 3, H, W)
        return torch.cat([self.image_tower(x), self.force_tower(f)], dim=1)  # (B, D)

    def forward_head(self, features: torch.Tensor) -> torch.Tensor:
        """I (B, D) -> velocities (B, steps, 3), m/s."""
        return self.head(features).view(-1, self.config.steps, 3)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.forward_head(self.forward_features(batch))  # (B, steps, 3)

    def output_loss(self, output: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Smooth-L1 loss of predicted velocities ``output`` (B, steps, 3) against ``batch["velocities"]``
        (B, steps, 3), zeroed from the first stop of ``batch["labels"]`` on (the recipe's loss hook)."""
        target = regression_targets(batch["velocities"], batch["labels"])
        return regression_loss(output, target, beta=self.config.beta)

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Smooth-L1 loss of this batch; needs ``batch["velocities"]`` (B, steps, 3) and ``batch["labels"]``."""
        return self.output_loss(self(batch), batch)

    def decode_output(self, output: torch.Tensor) -> torch.Tensor:
        """Velocities (B, steps, 3) -> labels (B, steps) int64 (:func:`decode` at ``config.stop_speed``; the
        recipe's decoding hook)."""
        return decode(output, self.config.stop_speed)

    @staticmethod
    def mirror_output(output: torch.Tensor) -> torch.Tensor:
        """The velocities (B, steps, 3) predicted for a push's mirror image, mapped back to the push: x -> -x (the
        mirror of ``benchmark.inputs.batch.mirror_``); the recipe's ``eval_mirror`` averages them with the push's."""
        back = output.clone()
        back[..., 0] = -back[..., 0]
        return back

    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor], stop_speed: float | None = None) -> torch.Tensor:
        """Labels (B, steps) int64 on the model's device: :func:`decode` of the predicted velocities.

        ``stop_speed`` defaults to ``config.stop_speed``. Leaves train / eval mode to the caller.
        """
        return decode(self(batch), self.config.stop_speed if stop_speed is None else stop_speed)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in asdict(self.config).items())


def decode(velocities: torch.Tensor, stop_speed: float = DEFAULT_STOP_SPEED) -> torch.Tensor:
    """Velocities (B, T, 3) -> labels (B, T) int64 on the same device.

    The dataset's quantiser (``benchmark.labels.directions.quantise``, numpy, float64) on every velocity, then
    everything after the first stop is stop (``terminate``).
    """
    v = velocities.detach().to("cpu", torch.float64).numpy()  # (B, T, 3)
    labels = terminate(quantise(v, stop_speed))  # (B, T) int64
    return torch.from_numpy(labels).to(velocities.device)


def regression_targets(velocities: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """The stored velocities (B, T, 3) with every step at or after the first stop label (B, T) set to zero."""
    if velocities.shape[:-1] != labels.shape or velocities.shape[-1] != 3:
        raise ValueError(f"velocities {tuple(velocities.shape)} do not fit labels {tuple(labels.shape)} (want (B, T, 3), (B, T))")
    moving = (labels == STOP).cumsum(dim=-1) == 0  # (B, T) True before the first stop
    return velocities * moving.unsqueeze(-1).to(velocities.dtype)  # (B, T, 3)


def regression_loss(pred: torch.Tensor, target: torch.Tensor, beta: float = REGRESSION_BETA) -> torch.Tensor:
    """Smooth L1 between predicted and target velocities (B, T, 3), m/s; mean over all B * T * 3 elements.

    Per element: 0.5 e^2 / beta if |e| < beta, else |e| - 0.5 beta (``torch.nn.functional.smooth_l1_loss``),
    computed in float32 (a bf16 autocast output included, as the cross entropy is).
    """
    if pred.shape != target.shape:
        raise ValueError(f"prediction {tuple(pred.shape)} and target {tuple(target.shape)} differ in shape")
    return nn.functional.smooth_l1_loss(pred.float(), target.float(), beta=beta, reduction="mean")


def build_regression(image_tower: str = "alexnet", depth: bool = False, **kwargs) -> RegressionNet:
    """A :class:`RegressionNet`; ``kwargs`` are :class:`RegressionConfig` fields."""
    return RegressionNet(RegressionConfig(image_tower=image_tower, depth=depth, **kwargs))


def velocities_from_table(values) -> np.ndarray:
    """The push table's ``velocities`` column (N rows of 18 floats) -> (N, 6, 3) float32, m/s."""
    return np.asarray(list(values), dtype=np.float32).reshape(-1, SEQUENCE_LENGTH, 3)


# ------------------------------------------------------------------------------------------ registration

# The CNN-RNN's recurrent knobs, which a profile sets for every network (configs/quick.yaml: hidden 256,
# input_init_std 0.02): the regression has no RNN, so its factories accept them and use neither (the head is
# PyTorch's default nn.Linear init). Any other unknown keyword is still an error.
RNN_ONLY_KWARGS = ("hidden", "input_init_std")


def _factory(image_tower: str):
    def build(**kwargs) -> RegressionNet:
        for key in RNN_ONLY_KWARGS:
            kwargs.pop(key, None)
        return build_regression(image_tower=image_tower, depth=False, **kwargs)

    return build


_TINY = {"fc_width": 64}  # a fast variant for smoke tests (same graph, narrow fc6 / fc7)
_PRETRAINED = {"fc_width": ALEXNET_FC_WIDTH}  # pretrained towers keep AlexNet's 4096-wide fc6 / fc7
_IN = ("rgb", "mask", "force_image")

regression_alexnet = register_model(
    "regression_alexnet", description="Regression (AlexNet): the CNN-RNN's towers, I -> one linear layer -> six 3-D "
    "velocities, smooth L1 (beta 0.05 m/s), decoded by the dataset's quantiser",
    input_contract=_IN, tiny_kwargs=_TINY, pretrained_kwargs=_PRETRAINED,
)(_factory("alexnet"))
regression_resnet = register_model(
    "regression_resnet", description="Regression (ResNet-18): as regression_alexnet with the ResNet-18 image tower",
    input_contract=_IN, tiny_kwargs=_TINY, pretrained_kwargs=_PRETRAINED,
)(_factory("resnet18"))
