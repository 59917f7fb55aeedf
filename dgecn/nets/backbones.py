"""The backbone choice (``extractor.backbone.name``): ResNet-18/34/50 or EfficientNet-Lite0.

Both return ``[C2, C3, C4, C5]`` at strides 4, 8, 16, 32 and expose ``channels`` and
``load_pretrained_state_dict(state, source)``; ``dgecn.run.load_backbone_weights`` does the
file I/O (the method code does none).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from .efficientnet import EfficientNetLite0
from .resnet import ResNet

__all__ = ["BACKBONES", "build_backbone"]

BACKBONES = ("resnet", "efficientnet_lite0")


def build_backbone(name: str = "resnet", **kwargs: Any) -> nn.Module:
    """``resnet`` takes ``depth``, ``width`` and ``channels_last``; ``efficientnet_lite0`` takes no
    size arguments (its pretrained weights fix them; ``extractor/backbone=efficientnet_lite0``
    has none), only ``channels_last``."""
    if name == "resnet":
        return ResNet(**kwargs)
    if name == "efficientnet_lite0":
        extra = sorted(set(kwargs) - {"channels_last"})
        if extra:
            raise ValueError(f"extractor.backbone: efficientnet_lite0 takes no {extra} (choose it with extractor/backbone=efficientnet_lite0)")
        return EfficientNetLite0(**kwargs)
    raise ValueError(f"extractor.backbone.name must be one of {list(BACKBONES)}, got {name!r}")
