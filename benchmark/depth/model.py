"""The depth network: a torchvision ResNet-18 encoder and a light upsampling decoder with skip connections.

``DepthNet()(rgb)``: ``rgb`` (B, 3, H, W) float, normalised with the ImageNet mean / std (as the image tower's
input, ``benchmark.inputs.batch.IMAGENET_MEAN``) -> (B, H, W) predicted *log* depth, log metres. Any H, W
(64 px for the quick profile, 224 for the paper one): each decoder stage is resized to its skip's size.

Shapes at a 64 x 64 input (H/k for any other)::

    stem   conv1 + bn + relu     (B,  64, 32, 32)   H/2
    layer1 (after max pool)      (B,  64, 16, 16)   H/4
    layer2                       (B, 128,  8,  8)   H/8
    layer3                       (B, 256,  4,  4)   H/16
    layer4                       (B, 512,  2,  2)   H/32
    decoder: up x2, concatenate the skip, conv3x3-BN-ReLU, four times -> (B, w, 32, 32), up x2, conv3x3 -> 1

The decoder widths are ``width * (4, 2, 1, 1)`` (``width`` 64 by default: 1.1M parameters beside the
encoder's 11.2M). The output layer's bias starts at the log of the training images' median depth
(:meth:`DepthNet.set_log_depth_bias`), so the first steps start from predictions of the right scale.

``pretrained``: ``"none"`` (torchvision's own init), ``"imagenet"`` (torchvision's IMAGENET1K_V1 weights,
downloaded once) or a path to a ResNet-18 state dict saved from torchvision (offline), loaded into the encoder
before the classifier is dropped; a file that does not fit is a :class:`PretrainedWeightsError` naming it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from benchmark.errors import PretrainedWeightsError
from benchmark.inputs.batch import IMAGENET_MEAN, IMAGENET_STD

ARCH = "depth_resnet18"  # the name a depth run is recorded under (tag forscene.model)
DEPTH_MIN_M = 0.1  # predictions are clipped to [DEPTH_MIN_M, DEPTH_MAX_M] before metrics and caching
DEPTH_MAX_M = 8.0  # = benchmark.inputs.batch.DEPTH_MAX_M: the depth channel clamps at 8 m anyway
DECODER_WIDTH = 64


def _resnet18_state(spec: str) -> tuple[Mapping[str, torch.Tensor], str]:
    """(state dict, where it came from) for ``spec`` "imagenet" or a path."""
    if str(spec).lower() == "imagenet":
        from torchvision.models import ResNet18_Weights

        weights = ResNet18_Weights.IMAGENET1K_V1
        try:
            return weights.get_state_dict(progress=False), "torchvision ImageNet weights for resnet18"
        except (OSError, RuntimeError) as err:
            raise PretrainedWeightsError(
                f"could not get the ImageNet weights for resnet18 ({weights.url}): {err}. Offline? Pass a local "
                "file instead: `--pretrained PATH`, a state dict saved from torchvision.models.resnet18") from err
    path = Path(spec).expanduser()
    if not path.is_file():
        raise PretrainedWeightsError(f"pretrained weights file not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # pickle / zip / torch errors: not a readable state dict
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__  # torch's is a page
        raise PretrainedWeightsError(f"could not read a state dict from {path}: {first[:200]}") from err
    if isinstance(state, Mapping) and isinstance(state.get("state_dict"), Mapping):
        state = state["state_dict"]
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise PretrainedWeightsError(f"{path} does not hold a state dict (a mapping of names to tensors)")
    return state, str(path)


def load_encoder_weights(net: nn.Module, spec: str | None) -> nn.Module:
    """Load ``spec`` into a plain torchvision ResNet-18 (the final ``fc.`` keys may be absent)."""
    if spec is None or str(spec).lower() == "none":
        return net
    state, source = _resnet18_state(spec)
    own = net.state_dict()
    missing = [k for k in own if k not in state and not k.startswith("fc.")]
    unexpected = [k for k in state if k not in own]
    if missing or unexpected:
        raise PretrainedWeightsError(f"{source} does not fit torchvision resnet18: missing keys {missing[:5]}, "
                                     f"unexpected keys {unexpected[:5]}")
    try:
        net.load_state_dict(state, strict=False)
    except RuntimeError as err:  # shapes
        raise PretrainedWeightsError(f"{source} does not fit torchvision resnet18: {err}") from err
    return net


def _conv_bn_relu(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class DepthNet(nn.Module):
    """RGB (B, 3, H, W), ImageNet-normalised -> log depth (B, H, W), log metres (see the module docstring)."""

    def __init__(self, pretrained: str | None = "none", width: int = DECODER_WIDTH):
        super().__init__()
        import torchvision

        net = load_encoder_weights(torchvision.models.resnet18(weights=None), pretrained)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu)  # H/2, 64
        self.pool = net.maxpool
        self.layer1, self.layer2, self.layer3, self.layer4 = net.layer1, net.layer2, net.layer3, net.layer4
        w4, w3, w2, w1 = 4 * width, 2 * width, width, width
        self.up4 = _conv_bn_relu(512 + 256, w4)  # layer4 up to H/16, with layer3
        self.up3 = _conv_bn_relu(w4 + 128, w3)  # H/8, with layer2
        self.up2 = _conv_bn_relu(w3 + 64, w2)  # H/4, with layer1
        self.up1 = _conv_bn_relu(w2 + 64, w1)  # H/2, with the stem
        self.head = nn.Conv2d(w1, 1, 3, padding=1)  # full resolution, log depth

    def set_log_depth_bias(self, log_depth: float) -> None:
        """Centre the initial output on ``log_depth`` (log metres): the head's bias; its weights stay random."""
        with torch.no_grad():
            self.head.bias.fill_(float(log_depth))

    @staticmethod
    def _up(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, size=like.shape[-2:], mode="bilinear", align_corners=False)

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"DepthNet expects (B, 3, H, W) RGB, got {tuple(rgb.shape)}")
        s = self.stem(rgb)  # (B, 64, H/2, W/2)
        f1 = self.layer1(self.pool(s))  # (B, 64, H/4)
        f2 = self.layer2(f1)  # (B, 128, H/8)
        f3 = self.layer3(f2)  # (B, 256, H/16)
        f4 = self.layer4(f3)  # (B, 512, H/32)
        x = self.up4(torch.cat([self._up(f4, f3), f3], dim=1))  # (B, 4w, H/16)
        x = self.up3(torch.cat([self._up(x, f2), f2], dim=1))  # (B, 2w, H/8)
        x = self.up2(torch.cat([self._up(x, f1), f1], dim=1))  # (B, w, H/4)
        x = self.up1(torch.cat([self._up(x, s), s], dim=1))  # (B, w, H/2)
        x = F.interpolate(x, size=rgb.shape[-2:], mode="bilinear", align_corners=False)  # (B, w, H, W)
        return self.head(x)[:, 0]  # (B, H, W) log metres

    def predict_m(self, rgb: torch.Tensor) -> torch.Tensor:
        """Depth in metres, clipped to [DEPTH_MIN_M, DEPTH_MAX_M]: (B, H, W)."""
        return self(rgb).exp().clamp(DEPTH_MIN_M, DEPTH_MAX_M)


def normalise_rgb(rgb_uint8: torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float32, ImageNet mean / std (the image tower's normalisation)."""

    x = rgb_uint8.permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std
