"""The two CNN towers of the paper's network (paper, "Model architecture"), built from torchvision.

* image tower: AlexNet (fc7 output, 4096 after ReLU) or ResNet-18 (512 pooled features), final
  classification layer removed, first conv widened from RGB to RGB-M (4 channels) or RGB-M-D (5 channels);
* force tower: AlexNet on the 3-channel force image, fc7 output.

Widening keeps the RGB filters of the (possibly pretrained) first conv and draws the extra channels' filters
from N(0, 0.01) (paper, "Network and optimization parameters", for the M channel; we use the same for depth).
Pretrained weights are therefore loaded into the plain torchvision network *before* surgery, with
torchvision's own key names (see :func:`load_pretrained`).

From scratch (``pretrained="none"``) AlexNet's convolutions and fc6 / fc7 are drawn with He et al.'s (2015)
``N(0, 2 / fan_in)`` and zero biases (:func:`he_init_`), not torchvision's default (PyTorch's
``kaiming_uniform(a=sqrt(5))``, variance ``1 / (3 fan_in)``), which shrinks the mean square by about 6x per
ReLU layer: seven layers take a unit input to ~1e-5 at fc7, and a from-scratch force tower trained with the
sequence loss then never leaves the constant prediction (measured on the default dataset, force tower alone,
300 AdamW steps at lr 3e-4: first-step val accuracy 14.8% = the majority class with torchvision's init,
69% after 200 steps with He init). ResNet-18 keeps torchvision's init (He, fan-out, with batch norm).
The pretrained AlexNet (ImageNet) is the paper's init and is not touched.

Inputs may be small (64x64 for a CPU quick profile) as well as 227 / 224: AlexNet ends in an adaptive
average pool, ResNet-18 in a global one. Normalising the RGB values (ImageNet mean / std) is the data
pipeline's job, not the towers'.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn
from benchmark.errors import PretrainedWeightsError
from benchmark.weights import he_init_  # noqa: F401  (re-exported: the zoo's from-scratch init)

TOWER_ARCHS = ("alexnet", "resnet18")
EXTRA_CHANNEL_STD = 0.01  # std of the N(0, std) init of the first conv's filters on M (and depth)
ALEXNET_FC_WIDTH = 4096  # fc6 / fc7 width of AlexNet; the tower's output size


# ------------------------------------------------------------------------------------ pretrained weights


def _arch_of(net: nn.Module) -> str:
    from torchvision.models import AlexNet, ResNet

    if isinstance(net, AlexNet):
        return "alexnet"
    if isinstance(net, ResNet):
        return "resnet18"
    raise TypeError(f"load_pretrained expects a torchvision AlexNet or ResNet, got {type(net).__name__}")


def _final_layer_prefix(arch: str) -> str:
    return "classifier.6." if arch == "alexnet" else "fc."  # the ImageNet classifier we remove anyway


def _imagenet_state_dict(arch: str) -> dict[str, torch.Tensor]:
    from torchvision.models import AlexNet_Weights, ResNet18_Weights

    weights = AlexNet_Weights.IMAGENET1K_V1 if arch == "alexnet" else ResNet18_Weights.IMAGENET1K_V1
    try:
        return weights.get_state_dict(progress=False)  # downloads to $TORCH_HOME/hub/checkpoints once
    except (OSError, RuntimeError) as err:  # URLError / no network / bad download
        raise PretrainedWeightsError(
            f"could not get the ImageNet weights for {arch} ({weights.url}): {err}. "
            f"Offline? Pass a local file instead: `--pretrained PATH`, where PATH holds a state dict saved "
            f"from torchvision, e.g. on a machine with internet: python -c \"import torch, torchvision; "
            f"torch.save(torchvision.models.{'alexnet' if arch == 'alexnet' else 'resnet18'}"
            f"(weights='IMAGENET1K_V1').state_dict(), '{arch}.pth')\" (or copy the cached file "
            f"{Path(weights.url).name} into $TORCH_HOME/hub/checkpoints)."
        ) from err


def _file_state_dict(path: Path) -> Mapping[str, torch.Tensor]:
    if not path.is_file():
        raise PretrainedWeightsError(f"pretrained weights file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle / zip / torch errors all mean "not a readable state dict"
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__  # torch's is a page
        raise PretrainedWeightsError(f"could not read a state dict from {path}: {first[:200]}") from err
    if isinstance(state, Mapping) and "state_dict" in state and isinstance(state["state_dict"], Mapping):
        state = state["state_dict"]  # a checkpoint wrapping the state dict
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise PretrainedWeightsError(f"{path} does not hold a state dict (a mapping of names to tensors)")
    return state


def load_pretrained(net: nn.Module, spec: str | None) -> nn.Module:
    """Load weights into a plain torchvision ``AlexNet`` / ``ResNet`` (before any surgery); returns ``net``.

    ``spec``: ``"none"`` (keep the random init), ``"imagenet"`` (torchvision's IMAGENET1K_V1 weights, downloaded
    once), or a path to a state dict with torchvision's key names. The final ImageNet classifier's keys may
    be absent (it is removed anyway). Raises :class:`PretrainedWeightsError` with a message naming the file or
    saying how to work offline.
    """
    if spec is None or str(spec).lower() == "none":
        return net
    arch = _arch_of(net)
    if str(spec).lower() == "imagenet":
        state, source = _imagenet_state_dict(arch), f"torchvision ImageNet weights for {arch}"
    else:
        path = Path(spec).expanduser()
        state, source = _file_state_dict(path), str(path)
    final = _final_layer_prefix(arch)
    own = net.state_dict()
    missing = [k for k in own if k not in state and not k.startswith(final)]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        raise PretrainedWeightsError(
            f"{source} does not fit torchvision {arch}: missing keys {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''}, unexpected keys {unexpected[:5]}"
            f"{' ...' if len(unexpected) > 5 else ''} (expected a state dict saved from torchvision.models.{arch})"
        )
    try:
        net.load_state_dict(state, strict=False)  # strict apart from the final classifier, checked above
    except RuntimeError as err:  # shape mismatches
        raise PretrainedWeightsError(f"{source} does not fit torchvision {arch}: {err}") from err
    return net


# ---------------------------------------------------------------------------------------------- surgery


def widen_conv(conv: nn.Conv2d, in_channels: int, extra_std: float = EXTRA_CHANNEL_STD) -> nn.Conv2d:
    """A copy of ``conv`` taking ``in_channels`` inputs: the old inputs' filters kept, the new ones N(0, std)."""
    old = conv.in_channels
    if in_channels == old:
        return conv
    if in_channels < old:
        raise ValueError(f"cannot narrow a conv from {old} to {in_channels} input channels")
    new = nn.Conv2d(
        in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding, conv.dilation,
        conv.groups, bias=conv.bias is not None, padding_mode=conv.padding_mode,
    ).to(device=conv.weight.device, dtype=conv.weight.dtype)
    with torch.no_grad():
        new.weight[:, :old].copy_(conv.weight)  # (out, old, k, k) RGB filters kept
        new.weight[:, old:].normal_(0.0, extra_std)  # (out, extra, k, k) M / depth filters
        if conv.bias is not None:
            new.bias.copy_(conv.bias)
    return new


def _narrow_alexnet(fc_width: int, pretrained: str | None) -> nn.Module:
    """torchvision AlexNet with fc6 / fc7 of width ``fc_width`` (fast tests), without ever initialising the
    54M-parameter 4096-wide classifier: built on the meta device, then the convs materialised and reset."""
    import torchvision

    if str(pretrained).lower() != "none":
        raise ValueError("fc_width != 4096 would discard the pretrained fc6 / fc7; use fc_width=4096")
    device = torch.empty(0).device  # the current default device
    with torch.device("meta"):
        net = torchvision.models.alexnet(weights=None)
    net.features = net.features.to_empty(device=device)
    for m in net.features:
        if isinstance(m, nn.Conv2d):
            m.reset_parameters()  # torchvision's AlexNet uses PyTorch's default init
    net.classifier[1] = nn.Linear(net.classifier[1].in_features, fc_width, device=device)  # fc6: 9216 -> w
    net.classifier[4] = nn.Linear(fc_width, fc_width, device=device)  # fc7
    net.classifier[6] = nn.Linear(fc_width, 1000, device=device)  # fc8 (dropped by the caller)
    return net


def build_tower_net(
    arch: str, in_channels: int, pretrained: str | None = "none", fc_width: int = ALEXNET_FC_WIDTH,
    extra_std: float = EXTRA_CHANNEL_STD,
) -> tuple[nn.Module, int]:
    """A torchvision network made into a feature tower: ``(net, out_dim)``; ``net(x)`` is ``(B, out_dim)``.

    Order: build with ``weights=None``, load ``pretrained`` (AlexNet from scratch: :func:`he_init_`), drop the
    classifier, widen the first conv.
    ``fc_width`` other than 4096 replaces AlexNet's fc6 / fc7 by narrower random layers (fast tests only).
    """
    import torchvision

    if arch not in TOWER_ARCHS:
        raise ValueError(f"unknown tower architecture {arch!r}; choose from {TOWER_ARCHS}")
    if arch == "alexnet":
        if fc_width == ALEXNET_FC_WIDTH:
            net = load_pretrained(torchvision.models.alexnet(weights=None), pretrained)
        else:
            net = _narrow_alexnet(fc_width, pretrained)
        net.classifier = net.classifier[:6]  # drop fc8: ends at fc7 + ReLU, (B, 4096); keys stay torchvision's
        if str(pretrained).lower() == "none":
            he_init_(net)  # from scratch: keep the activation scale through the 7 ReLU layers (see above)
        net.features[0] = widen_conv(net.features[0], in_channels, extra_std)
        return net, fc_width
    net = load_pretrained(torchvision.models.resnet18(weights=None), pretrained)
    net.fc = nn.Identity()  # (B, 512) global-average-pooled features
    net.conv1 = widen_conv(net.conv1, in_channels, extra_std)
    return net, 512


class ImageTower(nn.Module):
    """RGB-M(-D) image -> feature vector. ``x`` (B, in_channels, H, W) -> (B, out_dim)."""

    def __init__(self, arch: str = "alexnet", in_channels: int = 4, pretrained: str | None = "none",
                 fc_width: int = ALEXNET_FC_WIDTH, extra_std: float = EXTRA_CHANNEL_STD):
        super().__init__()
        self.arch, self.in_channels = arch, in_channels
        self.net, self.out_dim = build_tower_net(arch, in_channels, pretrained, fc_width, extra_std)

    @property
    def first_conv(self) -> nn.Conv2d:
        return self.net.features[0] if self.arch == "alexnet" else self.net.conv1

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != self.in_channels:
            raise ValueError(f"{type(self).__name__} expects {self.in_channels} channels, got {tuple(x.shape)}")
        return self.net(x)


class ForceTower(ImageTower):
    """The force image (B, 3, H, W) -> AlexNet fc7 features (B, 4096)."""

    def __init__(self, pretrained: str | None = "none", fc_width: int = ALEXNET_FC_WIDTH):
        super().__init__("alexnet", 3, pretrained, fc_width)


def force_tower_init(image_tower: str, pretrained: str, force_pretrained: str | None) -> str:
    """The force tower's (AlexNet) init: ``force_pretrained`` if given, else the image tower's when it fits
    (none, imagenet, or an AlexNet state dict); ValueError for a ResNet-18 state dict."""
    if force_pretrained is not None:
        return force_pretrained
    if str(pretrained).lower() in ("none", "imagenet") or image_tower == "alexnet":
        return pretrained  # the same ImageNet AlexNet / the same AlexNet state dict file
    raise ValueError(
        f"pretrained={pretrained!r} is a {image_tower} state dict, which does not fit the force "
        "tower (AlexNet): set force_pretrained to an AlexNet state dict path, 'imagenet' or 'none'"
    )

