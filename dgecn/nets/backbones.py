"""The backbone choice (``extractor.backbone.name``): ResNet-18/34/50 or EfficientNet-Lite0/1/2.

All return ``[C2, C3, C4, C5]`` at strides 4, 8, 16, 32 and expose ``channels`` and
``load_pretrained_state_dict(state, source)``; ``dgecn.run.load_backbone_weights`` does the
file I/O (the method code does none).
"""

from __future__ import annotations

from typing import Any

from torch import nn

from .efficientnet import EfficientNetLite
from .resnet import ResNet

__all__ = ["BACKBONES", "build_backbone"]

#: ``extractor.backbone.name`` -> the EfficientNet-Lite variant
LITE_VARIANTS = {"efficientnet_lite0": 0, "efficientnet_lite1": 1, "efficientnet_lite2": 2}
BACKBONES = ("resnet", *LITE_VARIANTS)


def build_backbone(name: str = "resnet", **kwargs: Any) -> nn.Module:
    """``resnet`` takes ``depth``, ``width`` and ``channels_last``; ``efficientnet_lite{0,1,2}``
    take no size arguments (their pretrained weights fix them; ``extractor/backbone=efficientnet_lite0``
    has none), only ``channels_last``."""
    if name == "resnet":
        return ResNet(**kwargs)
    if name in LITE_VARIANTS:
        extra = sorted(set(kwargs) - {"channels_last"})
        if extra:
            raise ValueError(f"extractor.backbone: {name} takes no {extra} (choose it with extractor/backbone={name})")
        return EfficientNetLite(LITE_VARIANTS[name], **kwargs)
    raise ValueError(f"extractor.backbone.name must be one of {list(BACKBONES)}, got {name!r}")
