"""A small feature-pyramid decoder: backbone stages -> one stride-4 feature map."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["FPNDecoder"]


class FPNDecoder(nn.Module):
    """Top-down pathway with lateral 1x1 connections (Lin et al. 2017), fused at stride 4.

    Args:
        in_channels: channels of the backbone stages (strides 4, 8, 16, 32).
        channels: width of every level and of the output.

    ``forward([C2, C3, C4, C5]) -> (B, channels, H/4, W/4)``.
    """

    def __init__(self, in_channels: Sequence[int], channels: int = 64) -> None:
        super().__init__()
        self.lateral = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in in_channels)
        self.smooth = nn.Sequential(nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels), nn.ReLU(inplace=True))
        self.channels = channels

    def forward(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        x = self.lateral[-1](feats[-1])
        for lat, f in zip(reversed(self.lateral[:-1]), reversed(feats[:-1])):
            x = lat(f) + F.interpolate(x, size=f.shape[-2:], mode="nearest")
        return self.smooth(x)
