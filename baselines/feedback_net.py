"""Beyond the paper: the force as numbers, an object-centred view, and a decoder that sees its own labels.

The paper's network (``baselines.cnn_rnn``) sees the force only as a coloured blob in a second image and the
queried object only as a blurred box channel, and its RNN gets the same vector I at every step without ever
seeing what it predicted before. :class:`FeedbackNet` keeps the paper's image tower (ResNet-18 on RGB-M-D) and
changes three things, each a switch of :class:`FeedbackConfig` so that the README's ablation can add or
remove it:

* ``force_vector`` - the push as numbers (``batch["force_vector"]``, see ``benchmark.inputs.batch``: azimuth
  cos / sin, the impulse on the force image's log scale, impact pixel and box), through a two-layer MLP;
* ``crop`` - an object-centred view: the image (all channels) resampled around the query object's box, the box
  widened ``crop_context`` times about its centre (the object and what it may hit), at ``crop_size`` px, with
  ``torchvision.ops.roi_align``, through a second ResNet-18 tower;
* ``decoder="feedback"`` - a GRU whose input at step t is the embedding of label t-1 (a start token at t=0)
  beside the fused features: trained with teacher forcing (the true previous label, while ``self.training``
  and the batch holds ``labels``), decoded greedily otherwise (its own argmax fed back). ``decoder="paper"``
  is the paper's identity-initialised ReLU RNN (``baselines.cnn_rnn``) on the same features.

``tower="small"`` replaces both ResNet-18s by :class:`SmallTower` (four stride-2 3x3 conv + batch norm + ReLU
blocks, 32-64-128-256 channels, global average pool: about 0.4M parameters, a few times cheaper per image
than ResNet-18 at 64 px), ``global_image=False`` drops the whole-image tower (the crop and the numbers
remain), ``decoder="steps"`` reads the six steps' logits from I with one linear layer (independent steps,
the paper's per-step decoding without a recurrence), and ``dropout`` drops units of I in training.
Two auxiliary tasks, each a linear layer on I trained beside the sequence loss (multi-task learning; the test
input is still the image and the force only): ``aux_velocity`` > 0 regresses the six sampled centre-of-mass
velocities (B, 6, 3) m/s with the regression baseline's smooth-L1 loss against the same targets
(``baselines.regression``: zero from the first stop on), ``aux_category`` > 0 classifies the pushed object's
category (``batch["category"]``, the index in ``PUSHED_CATEGORIES``; -1, an unknown name, is ignored), each
loss weighted by its value. With either, :meth:`FeedbackNet.forward` returns a dict (``logits`` and the
auxiliary outputs) and only the logits are decoded (:meth:`FeedbackNet.sequence_logits`,
:meth:`FeedbackNet.auxiliary_loss`: the recipe's hooks).
``force_image=True`` adds the paper's AlexNet force tower on the force image. The fused vector
``I = ReLU(W [image; crop; force])`` (``hidden`` units) is ``forward_features``. Loss and decoding are the
suite's (the recipe's sequence cross entropy; greedy, cut at the first stop).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from baselines.cnn_rnn import init_paper_rnn_, unroll_paper_rnn
from baselines.towers import ALEXNET_FC_WIDTH, ForceTower, ImageTower
from benchmark.labels.directions import NUM_CLASSES, SEQUENCE_LENGTH, terminate
from benchmark.registry import INPUT_CHANNELS, register_model
from benchmark.scenes.categories import PUSHED_CATEGORIES

FORCE_VECTOR_DIM = INPUT_CHANNELS["force_vector"]


@dataclass
class FeedbackConfig:
    depth: bool = True  # image tower input RGB-M-D (5 channels) instead of RGB-M (4)
    force_vector: bool = True  # read the push as numbers (batch["force_vector"])
    force_image: bool = False  # also read the force image with the paper's AlexNet force tower
    crop: bool = True  # an object-centred view through a second ResNet-18
    crop_size: int = 48  # px of the object-centred view
    crop_context: float = 2.5  # the view spans the box widened this many times about its centre
    decoder: str = "feedback"  # "feedback" (GRU + previous label) | "paper" (the paper's ReLU RNN) | "steps"
    tower: str = "resnet18"  # image and crop towers: "resnet18" (torchvision) | "small" (SmallTower)
    global_image: bool = True  # the whole-image tower (False: only the crop and the numbers see the image)
    dropout: float = 0.0  # dropout on the fused features I in training
    aux_velocity: float = 0.0  # weight of the auxiliary velocity regression (0: none)
    aux_category: float = 0.0  # weight of the auxiliary category classification (0: none)
    hidden: int = 256  # fused feature / decoder state size
    label_embedding: int = 32  # size of the previous-label embedding (feedback decoder)
    steps: int = SEQUENCE_LENGTH
    num_classes: int = NUM_CLASSES
    fc_width: int = ALEXNET_FC_WIDTH  # AlexNet fc6 / fc7 width of the optional force tower
    input_init_std: float = 0.02  # N(0, std) init of the paper decoder's input weights (baselines.cnn_rnn)
    pretrained: str = "none"  # image / crop tower init: "none" | "imagenet" | a torchvision ResNet-18 state dict

    @property
    def image_channels(self) -> int:
        return 5 if self.depth else 4

    def check(self) -> None:
        if self.decoder not in ("feedback", "paper", "steps"):
            raise ValueError(f"decoder must be 'feedback', 'paper' or 'steps', got {self.decoder!r}")
        if self.tower not in ("resnet18", "small"):
            raise ValueError(f"tower must be 'resnet18' or 'small', got {self.tower!r}")
        if self.tower == "small" and str(self.pretrained).lower() != "none":
            raise ValueError(f"tower='small' has no pretrained weights, got pretrained={self.pretrained!r}")
        if not (self.global_image or self.crop):
            raise ValueError("the model needs the image: set global_image or crop")
        if self.aux_velocity < 0 or self.aux_category < 0:
            raise ValueError(f"aux_velocity and aux_category must be >= 0, got {self.aux_velocity}, "
                             f"{self.aux_category}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")
        if not (self.force_vector or self.force_image):
            raise ValueError("the model needs the force: set force_vector or force_image")
        if self.crop_size < 32 or self.crop_context <= 0:
            raise ValueError(f"crop_size must be >= 32 px and crop_context > 0, got {self.crop_size}, "
                             f"{self.crop_context}")


def object_crops(image: torch.Tensor, force_vector: torch.Tensor, size: int, context: float) -> torch.Tensor:
    """The object-centred views (B, C, size, size) of ``image`` (B, C, H, W) around each push's box.

    The box comes from ``force_vector[:, 5:9]`` (``x0 / W - 0.5, y0 / H - 0.5, x1 / W - 0.5, y1 / H - 0.5``, the
    source-relative box, so the same at any input size), widened ``context`` times about its centre (at least
    4 input px), resampled bilinearly (``roi_align``, ``aligned=True``; outside the image reads as 0).
    """
    from torchvision.ops import roi_align

    b, _, h, w = image.shape
    rel = force_vector[:, 5:9] + 0.5  # (B, 4) in [0, 1] of the image
    scale = torch.tensor([w, h, w, h], dtype=image.dtype, device=image.device)
    x0, y0, x1, y1 = (rel * scale).unbind(dim=1)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half_w = ((x1 - x0).clamp_min(4.0) * context) / 2
    half_h = ((y1 - y0).clamp_min(4.0) * context) / 2
    rois = torch.stack([torch.arange(b, dtype=image.dtype, device=image.device),
                        cx - half_w, cy - half_h, cx + half_w, cy + half_h], dim=1)  # (B, 5)
    return roi_align(image, rois, output_size=(size, size), spatial_scale=1.0, sampling_ratio=2, aligned=True)


class SmallTower(nn.Module):
    """A light image tower: ``x`` (B, C, H, W) -> (B, 256). Four blocks of stride-2 3x3 conv (no bias), batch
    norm and ReLU (32, 64, 128, 256 channels, torchvision's He fan-out init of ResNet), global average pool."""

    def __init__(self, in_channels: int, widths: tuple[int, ...] = (32, 64, 128, 256)):
        super().__init__()
        layers, c = [], in_channels
        for w in widths:
            layers += [nn.Conv2d(c, w, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True)]
            c = w
        self.net = nn.Sequential(*layers, nn.AdaptiveAvgPool2d(1), nn.Flatten())
        self.out_dim = c
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def _tower(c: FeedbackConfig) -> nn.Module:
    return SmallTower(c.image_channels) if c.tower == "small" else ImageTower("resnet18", c.image_channels,
                                                                                c.pretrained)


class FeedbackNet(nn.Module):
    def __init__(self, config: FeedbackConfig):
        super().__init__()
        config.check()
        self.config = c = config
        self.image_tower = _tower(c) if c.global_image else None
        parts = self.image_tower.out_dim if c.global_image else 0
        self.crop_tower = _tower(c) if c.crop else None
        parts += self.crop_tower.out_dim if c.crop else 0
        self.force_mlp = None
        if c.force_vector:
            self.force_mlp = nn.Sequential(nn.Linear(FORCE_VECTOR_DIM, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU())
            parts += 128
        self.force_tower = ForceTower("none", c.fc_width) if c.force_image else None
        parts += self.force_tower.out_dim if c.force_image else 0
        self.fuse = nn.Sequential(nn.Linear(parts, c.hidden), nn.ReLU(), nn.Dropout(c.dropout))  # I
        self.feature_dim = c.hidden
        self.velocity_head = nn.Linear(c.hidden, c.steps * 3) if c.aux_velocity > 0 else None
        self.category_head = nn.Linear(c.hidden, len(PUSHED_CATEGORIES)) if c.aux_category > 0 else None
        if c.decoder == "steps":
            self.head = nn.Linear(c.hidden, c.steps * c.num_classes)
            return
        if c.decoder == "feedback":
            self.embed = nn.Embedding(c.num_classes + 1, c.label_embedding)  # + a start token
            self.init_state = nn.Linear(c.hidden, c.hidden)
            self.cell = nn.GRUCell(c.hidden + c.label_embedding, c.hidden)
        else:
            self.rnn_start = nn.Linear(c.hidden, c.hidden)
            self.rnn_step = nn.Linear(2 * c.hidden, c.hidden)
            init_paper_rnn_(self.rnn_start, self.rnn_step, c.hidden, c.input_init_std)
        self.head = nn.Linear(c.hidden, c.num_classes)

    def forward_features(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The fused embedding I: (B, hidden)."""
        x = batch["image"]  # (B, 4|5, H, W)
        parts = [self.image_tower(x)] if self.image_tower is not None else []
        if self.crop_tower is not None:
            parts.append(self.crop_tower(object_crops(x, batch["force_vector"], self.config.crop_size,
                                                      self.config.crop_context)))
        if self.force_mlp is not None:
            parts.append(self.force_mlp(batch["force_vector"]))
        if self.force_tower is not None:
            parts.append(self.force_tower(batch["force_image"]))
        return self.fuse(torch.cat(parts, dim=1))

    def forward_head(self, features: torch.Tensor, labels: torch.Tensor | None = None) -> torch.Tensor:
        """Unroll the decoder from I (B, hidden): logits (B, T, C). ``labels`` (B, T): teacher forcing."""
        c = self.config
        if c.decoder == "steps":
            return self.head(features).view(-1, c.steps, c.num_classes)
        if c.decoder == "paper":
            return unroll_paper_rnn(features, self.rnn_start, self.rnn_step, self.head, c.steps)
        h = torch.tanh(self.init_state(features))
        prev = torch.full((features.shape[0],), c.num_classes, dtype=torch.long, device=features.device)  # start
        logits = []
        for t in range(c.steps):
            h = self.cell(torch.cat([features, self.embed(prev)], dim=1), h)
            out = self.head(h)  # (B, C)
            logits.append(out)
            prev = labels[:, t] if labels is not None else out.argmax(dim=1)
        return torch.stack(logits, dim=1)

    def forward(self, batch: dict[str, torch.Tensor]):
        """(B, T, C) logits; with an auxiliary task, a dict: ``logits`` (B, T, C) and ``velocity`` (B, T, 3) m/s
        and / or ``category`` (B, 50) logits."""
        teacher = batch.get("labels") if self.training else None
        features = self.forward_features(batch)
        logits = self.forward_head(features, teacher)  # (B, T, C)
        if self.velocity_head is None and self.category_head is None:
            return logits
        out = {"logits": logits}
        if self.velocity_head is not None:
            out["velocity"] = self.velocity_head(features).view(-1, self.config.steps, 3)
        if self.category_head is not None:
            out["category"] = self.category_head(features)
        return out

    @staticmethod
    def sequence_logits(output) -> torch.Tensor:
        """The sequence logits (B, T, C) of :meth:`forward`'s output (the recipe's loss and decoding read these)."""
        return output["logits"] if isinstance(output, dict) else output

    def auxiliary_loss(self, output, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The weighted auxiliary losses (module docstring) of :meth:`forward`'s output; 0 without auxiliary
        tasks. Added by the recipe to its sequence loss."""
        if not isinstance(output, dict):
            return output.new_zeros(())
        loss = output["logits"].new_zeros(())
        if "velocity" in output:
            from baselines.regression import (
                REGRESSION_BETA,
                regression_loss,
                regression_targets,
            )

            target = regression_targets(batch["velocities"], batch["labels"])
            loss = loss + self.config.aux_velocity * regression_loss(output["velocity"], target, beta=REGRESSION_BETA)
        if "category" in output:
            category = batch["category"]
            if bool((category >= 0).any()):
                loss = loss + self.config.aux_category * F.cross_entropy(output["category"], category, ignore_index=-1)
        return loss

    @torch.no_grad()
    def predict(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Greedy decoding (own labels fed back), cut at the first stop: (B, T) int64."""
        return terminate(self.forward_head(self.forward_features(batch)).argmax(dim=-1))

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in asdict(self.config).items())


def build_feedback(**kwargs) -> FeedbackNet:
    return FeedbackNet(FeedbackConfig(**kwargs))


feedback_resnet_depth = register_model(
    "feedback_resnet_depth",
    description="Beyond the paper: ResNet-18 RGB-M-D image tower + object-centred crop tower + the force as "
    "numbers, GRU decoder fed its previous label (teacher forcing in training)",
    input_contract=("rgb", "mask", "depth", "force_vector"),
    tiny_kwargs=dict(hidden=32, crop_size=32),
)(build_feedback)


def build_cropforce(**kwargs) -> FeedbackNet:
    """``cropforce_depth``: :class:`FeedbackNet` with the light towers and the per-step head. The shipped profiles
    also set ``global_image=False`` (only the crop sees the image); the factory keeps ``FeedbackConfig``'s
    ``True`` so that checkpoints written before that choice (their configs lack the key) rebuild as trained."""
    return FeedbackNet(FeedbackConfig(**{**CROPFORCE_DEFAULTS, **kwargs}))


CROPFORCE_DEFAULTS = dict(tower="small", decoder="steps")

cropforce_depth = register_model(
    "cropforce_depth",
    description="Beyond the paper: a light CNN on an object-centred crop of the RGB-M-D image (the profiles' "
    "setting; model_kwargs.global_image=true adds a whole-image tower), the force as numbers, one linear layer "
    "to the six steps' logits",
    input_contract=("rgb", "mask", "depth", "force_vector"),
    tiny_kwargs=dict(hidden=32, crop_size=32),
)(build_cropforce)

def build_cropforce_rgb(**kwargs) -> FeedbackNet:
    """``cropforce``: ``cropforce_depth`` without the depth channel (RGB-M towers)."""
    return build_cropforce(**{"depth": False, **kwargs})


cropforce = register_model(
    "cropforce",
    description="Beyond the paper: cropforce_depth on RGB-M, without the depth channel",
    input_contract=("rgb", "mask", "force_vector"),
    tiny_kwargs=dict(hidden=32, crop_size=32),
)(build_cropforce_rgb)
