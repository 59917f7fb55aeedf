"""ResNet-18/34/50 backbones with torchvision's parameter names (torchvision itself cannot be
installed beside our CPU torch).

The module tree mirrors ``torchvision.models.resnet`` (``conv1``, ``bn1``, ``layer1`` ...
``layer4``, blocks with ``conv1``/``bn1``/.../``downsample.0``/``downsample.1``; ResNet-50 is
the v1.5 Bottleneck with the stride on the 3x3 convolution), so a torchvision state dict loads
key for key (``load_torchvision_state_dict``). The classifier (``avgpool``, ``fc``) is left out:
the backbone returns the feature maps of the four stages at strides 4, 8, 16 and 32.

``width`` multiplies every channel count (64 -> round(64 width)), for CPU-sized networks;
pretrained weights need ``width=1``.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

__all__ = ["ResNet", "BasicBlock", "Bottleneck", "RESNET_LAYERS", "BackboneWeightsError", "load_backbone_state"]


class BackboneWeightsError(ValueError):
    """A state dict does not fit the backbone (names the keys that differ)."""


def load_backbone_state(module: nn.Module, state: Mapping[str, torch.Tensor], head: tuple[str, ...], source: str, label: str) -> list[str]:
    """Copy ``state`` into ``module`` strictly over its keys; the classifier keys (prefixes
    ``head``) are ignored and returned, BatchNorm's ``num_batches_tracked`` may be absent, a
    ``{"state_dict": ...}`` wrapper is unwrapped. A missing, unexpected or differently shaped
    key raises ``BackboneWeightsError`` naming ``source``, ``label`` and the keys."""
    if "state_dict" in state and isinstance(state["state_dict"], Mapping):  # a Lightning-style wrapper
        state = state["state_dict"]
    ignored = sorted(k for k in state if k.startswith(head))
    given = {k: v for k, v in state.items() if not k.startswith(head)}
    own = module.state_dict()
    missing = sorted(k for k in own if k not in given and not k.endswith("num_batches_tracked"))
    unexpected = sorted(k for k in given if k not in own)
    shapes = sorted(f"{k}: {tuple(given[k].shape)} vs {tuple(own[k].shape)}" for k in own if k in given and given[k].shape != own[k].shape)
    if missing or unexpected or shapes:
        parts = [f"{source} does not fit {label}"]
        for what, keys in (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatches (file vs model)", shapes)):
            if keys:
                parts.append(f"{what} ({len(keys)}): {', '.join(keys[:8])}{' ...' if len(keys) > 8 else ''}")
        raise BackboneWeightsError("; ".join(parts))
    with torch.no_grad():
        for k, v in given.items():
            own[k].copy_(v)
    return ignored


class BasicBlock(nn.Module):
    """Two 3x3 convolutions (ResNet-18/34)."""

    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        out = planes * self.expansion
        self.downsample = (
            nn.Sequential(nn.Conv2d(inplanes, out, 1, stride, bias=False), nn.BatchNorm2d(out)) if stride != 1 or inplanes != out else None
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(y)) + identity)


class Bottleneck(nn.Module):
    """1x1 - 3x3 (stride) - 1x1 x4 (ResNet-50, torchvision's v1.5)."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        out = planes * self.expansion
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = (
            nn.Sequential(nn.Conv2d(inplanes, out, 1, stride, bias=False), nn.BatchNorm2d(out)) if stride != 1 or inplanes != out else None
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        return self.relu(self.bn3(self.conv3(y)) + identity)


RESNET_LAYERS: dict[int, tuple[type[nn.Module], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
}


class ResNet(nn.Module):
    """ResNet backbone: ``forward(x (B,3,H,W)) -> [C2, C3, C4, C5]`` at strides 4, 8, 16, 32.

    Args:
        depth: 18, 34 or 50.
        width: channel multiplier (1 = torchvision's sizes).
        channels_last: run in the NHWC memory format (the same values).

    Attributes:
        channels: the four stages' output channels; strides: ``(4, 8, 16, 32)``.
    """

    strides = (4, 8, 16, 32)

    def __init__(self, depth: int = 18, width: float = 1.0, channels_last: bool = False) -> None:
        super().__init__()
        if depth not in RESNET_LAYERS:
            raise ValueError(f"extractor.backbone.depth must be one of {sorted(RESNET_LAYERS)}, got {depth}")
        if not width > 0:
            raise ValueError(f"extractor.backbone.width must be > 0, got {width}")
        block, counts = RESNET_LAYERS[depth]
        self.depth, self.width = depth, float(width)
        base = max(1, round(64 * width))
        self.conv1 = nn.Conv2d(3, base, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(base)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        inplanes, channels = base, []
        for i, n in enumerate(counts):
            planes = base * 2**i
            blocks = []
            for j in range(n):
                blocks.append(block(inplanes, planes, 2 if (j == 0 and i > 0) else 1))
                inplanes = planes * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))
            channels.append(inplanes)
        self.channels = tuple(channels)
        for m in self.modules():  # torchvision's initialisation
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        self.channels_last = bool(channels_last)
        if self.channels_last:
            self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        feats = []
        for i in range(1, 5):
            x = getattr(self, f"layer{i}")(x)
            feats.append(x)
        return feats

    def load_torchvision_state_dict(self, state: Mapping[str, torch.Tensor], source: str = "state dict") -> list[str]:
        """Load a torchvision ResNet state dict, strictly over the backbone's keys.

        The classifier keys (``fc.*``) are ignored and returned; BatchNorm's
        ``num_batches_tracked`` may be absent (older files). Any other missing or unexpected
        key, or a shape that differs (e.g. ``width != 1``), raises ``BackboneWeightsError``
        naming ``source`` and the keys.
        """
        return load_backbone_state(self, state, ("fc.",), source, f"ResNet-{self.depth} (width {self.width:g})")

    load_pretrained_state_dict = load_torchvision_state_dict  # the interface every backbone shares
