"""The paper's network (Mottaghi et al. 2016, "Model"): image and force towers + an identity-initialised ReLU RNN.

    I    = [image_tower(x); force_tower(f)]          x: RGB-M(-D) image, f: force image
    h_0  = ReLU(W0 I)                                 "the first hidden unit is only a function of I"
    h_t  = ReLU(W [I; h_{t-1}])    t = 1 .. T-1       one W shared over steps; its h-part starts as identity
    o_t  = SoftMax(g(h_t))                            g: linear, "augmented by a ReLU" (see below)

Reading of g. The paper says "g is a linear function, which is augmented by a ReLU". A ReLU *after* the
linear map would make every logit >= 0 (a class could never be scored below an unscored one, and dead units
get no gradient); and the authors' released code (allenai/forces, layers/RNNlayer.lua, ``maxUnit``) applies a
plain ``nn.Linear(hidDim, outDim)`` to the hidden state, which is itself the output of ``Linear + ReLU``. So
we read the ReLU as the one in front of g: g(h) = Linear(ReLU(h)) = Linear(h_t), since h_t is already a ReLU
output. Logits are unconstrained and go to a cross entropy (the softmax lives in the loss / in argmax).

Unlike the released code (separate weights per step, no identity init; docs/conventions.md, "The released
code"), we follow the text: W is shared across steps and its recurrent block is initialised to the identity,
after Le et al. 2015 (IRNN), whom the paper cites; the I-block and W0 are drawn from N(0, ``input_init_std``),
biases zero. The input I is the same at every step and no predicted label is fed back, so the whole sequence is
one unrolled pass (no teacher forcing) and greedy decoding is a per-step argmax, cut at the first stop.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from baselines.towers import (
    ALEXNET_FC_WIDTH,
    EXTRA_CHANNEL_STD,
    ForceTower,
    ImageTower,
    force_tower_init,
)
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH, terminate
from benchmark.registry import register_model


@dataclass
class CnnRnnConfig:
    image_tower: str = "alexnet"  # "alexnet" (fc7, 4096) | "resnet18" (pooled, 512)
    depth: bool = False  # image tower input RGB-M-D (5 channels) instead of RGB-M (4)
    hidden: int = 1000  # RNN hidden units (paper: 1000)
    steps: int = SEQUENCE_LENGTH  # T: predicted velocity steps (6)
    num_classes: int = NUM_CLASSES  # |L|: 17 directions + stop
    pretrained: str = "none"  # image tower init: "none" | "imagenet" | path to a torchvision state dict
    force_pretrained: str | None = None  # force tower (AlexNet) init; None: follow `pretrained` (see below)
    fc_width: int = ALEXNET_FC_WIDTH  # AlexNet fc6/fc7 width, both towers (4096; smaller only for fast tests)
    extra_channel_std: float = EXTRA_CHANNEL_STD  # N(0, std) init of the first conv's M / depth filters
    input_init_std: float = 0.001  # N(0, std) init of W0 and the I-block of W (Le et al. 2015)
    image_dropout: float = 0.0  # training only: P(a push's image-tower features are zeroed) (paper: 0)

    @property
    def image_channels(self) -> int:
        return 5 if self.depth else 4

    def resolved_force_pretrained(self) -> str:
        """The force tower's init (``baselines.towers.force_tower_init``)."""
        return force_tower_init(self.image_tower, self.pretrained, self.force_pretrained)


@torch.no_grad()
def init_paper_rnn_(start: nn.Linear, step: nn.Linear, input_dim: int, std: float) -> None:
    """The paper's RNN init (module docstring): W0 and the I-block of W ~ N(0, std), W's recurrent block the
    identity, biases zero. ``start``: I -> h_0; ``step``: [I; h_{t-1}] -> h_t; ``input_dim`` = D."""
    start.weight.normal_(0.0, std)
    start.bias.zero_()
    step.weight[:, :input_dim].normal_(0.0, std)  # (h, D) I-block
    step.weight[:, input_dim:].copy_(torch.eye(step.out_features))  # (h, h) recurrent block = identity
    step.bias.zero_()


def unroll_paper_rnn(features: torch.Tensor, start: nn.Linear, step: nn.Linear, head: nn.Linear,
                     steps: int) -> torch.Tensor:
    """h_0 = ReLU(W0 I), h_t = ReLU(W [I; h_{t-1}]), o_t = g(h_t): logits (B, steps, num_classes)."""
    h = torch.relu(start(features))  # (B, hidden) h_0
    logits = [head(h)]  # o_0 before softmax: (B, num_classes)
    for _ in range(1, steps):
        h = torch.relu(step(torch.cat([features, h], dim=1)))  # (B, hidden) h_t
        logits.append(head(h))
    return torch.stack(logits, dim=1)  # (B, T, num_classes)


def drop_modality(features: torch.Tensor, p: float, training: bool) -> torch.Tensor:
    """Modality dropout (Neverova et al. 2016, "ModDrop"): in training, each row of ``features`` (B, D) is
    zeroed with probability ``p``, the kept rows unscaled (so a test-time row looks like a kept training
    row); the identity in eval mode or at p = 0. Drawn from torch's global generator (seeded by the run)."""
    if not training or p <= 0.0:
        return features
    keep = torch.rand(features.shape[0], 1, device=features.device) >= p  # (B, 1)
    return features * keep.to(features.dtype)


class CnnRnn(nn.Module):
    def __init__(self, config: CnnRnnConfig):
        super().__init__()
        if not 0.0 <= config.image_dropout <= 1.0:
            raise ValueError(f"image_dropout must be in [0, 1], got {config.image_dropout}")
        self.config = config
        self.image_tower = ImageTower(
            config.image_tower, config.image_channels, config.pretrained, config.fc_width, config.extra_channel_std
        )
        self.force_tower = ForceTower(config.resolved_force_pretrained(), config.fc_width)
        d, h = self.image_tower.out_dim + self.force_tower.out_dim, config.hidden
        self.feature_dim = d  # D: size of the joint embedding I
        self.rnn_start = nn.Linear(d, h)  # W0: I -> h_0
        self.rnn_step = nn.Linear(d + h, h)  # W: [I; h_{t-1}] -> h_t, shared over steps
        self.head = nn.Linear(h, config.num_classes)  # g: h_t -> logits
        self.reset_rnn_parameters()

    def reset_rnn_parameters(self) -> None:
        init_paper_rnn_(self.rnn_start, self.rnn_step, self.feature_dim, self.config.input_init_std)

    def forward_features(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The joint embedding I: (B, D), D = image tower dim + 4096."""
        x, f = batch["image"], batch["force_image"]  # (B, 4|5, H, W), (B, 3, H, W)
        return torch.cat([drop_modality(self.image_tower(x), self.config.image_dropout, self.training),
                          self.force_tower(f)], dim=1)  # (B, D)

    def forward_head(self, features: torch.Tensor) -> torch.Tensor:
        """Unroll the RNN from I (B, D): logits (B, T, num_classes)."""
        return unroll_paper_rnn(features, self.rnn_start, self.rnn_step, self.head, self.config.steps)

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.forward_head(self.forward_features(batch))  # (B, T, num_classes)

    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Greedy decoding: v_t = argmax o_t until the first stop, stop after it. (B, T) int64.

        Leaves train / eval mode to the caller (call ``model.eval()`` first for deterministic dropout).
        """
        return terminate(self(batch).argmax(dim=-1))

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in asdict(self.config).items())


def _factory(image_tower: str, depth: bool):
    def build(**kwargs) -> CnnRnn:
        return CnnRnn(CnnRnnConfig(image_tower=image_tower, depth=depth, **kwargs))

    return build


_TINY = dict(hidden=32, fc_width=64)  # a fast variant for smoke tests (same graph, narrow fc6/fc7 and RNN)
_PRETRAINED = dict(fc_width=ALEXNET_FC_WIDTH)  # pretrained towers keep AlexNet's 4096-wide fc6 / fc7
_IN = ("rgb", "mask", "force_image")
_IN_D = ("rgb", "mask", "depth", "force_image")

alexnet = register_model(
    "alexnet", description="Ours w/ AlexNet: AlexNet RGB-M image tower + AlexNet force tower + ReLU RNN",
    input_contract=_IN, tiny_kwargs=_TINY, pretrained_kwargs=_PRETRAINED,
)(_factory("alexnet", False))
alexnet_depth = register_model(
    "alexnet_depth", description="Ours w/ AlexNet + depth: RGB-M-D image tower, otherwise as alexnet",
    input_contract=_IN_D, tiny_kwargs=_TINY, pretrained_kwargs=_PRETRAINED,
)(_factory("alexnet", True))
resnet = register_model(
    "resnet", description="Ours w/ ResNet-18: ResNet-18 RGB-M image tower + AlexNet force tower + ReLU RNN",
    input_contract=_IN, tiny_kwargs=_TINY, pretrained_kwargs=_PRETRAINED,
)(_factory("resnet18", False))
resnet_depth = register_model(
    "resnet_depth", description="Ours w/ ResNet-18 + depth: RGB-M-D image tower, otherwise as resnet",
    input_contract=_IN_D, tiny_kwargs=_TINY, pretrained_kwargs=_PRETRAINED,
)(_factory("resnet18", True))
