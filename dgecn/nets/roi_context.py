"""A RoI-wide context block: a small encoder-decoder on the RoI's feature grid, added back."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["RoIContext"]


def _conv_bn(cin: int, cout: int, stride: int = 1, relu: bool = True) -> nn.Sequential:
    layers = [nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(cout)]
    return nn.Sequential(*layers, nn.ReLU(inplace=True)) if relu else nn.Sequential(*layers)


class RoIContext(nn.Module):
    """``levels`` stride-2 3x3 convolutions down the RoI grid (32 -> 16 -> 8 at 2 levels), a 3x3
    at the coarsest, back up to the grid's half size (bilinear, + that level's features, a 3x3
    per level), and bilinear to the full grid, added to the input.

    Each cell of a RoI then sees most of the RoI (at 2 levels on a 32-cell grid a receptive
    field of about 20 cells, at 3 more than the grid) rather than the 5 cells of the fusion's
    and the head's two 3x3 convolutions; no convolution runs at the full grid, so at 2 levels the
    block costs about 1.3 times one more 3x3 there (forward + backward, 40 RoIs of 64 channels:
    0.083 s against 0.064 s on 2 CPU cores). The last BatchNorm (no ReLU after it) has its scale
    at 0, so the block starts as the identity (the RoI features pass unchanged until it has
    learned something; the ``zero_init_residual`` of torchvision's ResNet).

    Ours, not the paper's (its head is SegDriven's, whose RoI features come from a backbone run on
    the crop; ``extractor.roi_features=align`` resamples the full image's stride-4 map, whose
    cells see the object only through the FPN's coarse levels).

    Args:
        channels: the features' channels ``C`` (in = out).
        levels: stride-2 steps down (the grid's sides must be divisible by ``2 ** levels``).

    ``forward(x (n, C, R, R)) -> (n, C, R, R)``.
    """

    def __init__(self, channels: int, levels: int = 2) -> None:
        super().__init__()
        if levels < 1:
            raise ValueError(f"extractor.roi_context must be >= 1 levels to build a RoIContext (0 = no block), got {levels}")
        self.levels = int(levels)
        self.down = nn.ModuleList(_conv_bn(channels, channels, stride=2) for _ in range(levels))
        self.middle = _conv_bn(channels, channels, relu=levels > 1)
        self.up = nn.ModuleList(_conv_bn(channels, channels, relu=i < levels - 2) for i in range(levels - 1))
        last = self.up[-1] if levels > 1 else self.middle  # conv + BatchNorm, no ReLU: a ReLU at 0 would pass no gradient
        nn.init.zeros_(last[1].weight)  # its BatchNorm's scale: the block starts as the identity and learns from there

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] % (2**self.levels) or x.shape[-2] % (2**self.levels):
            raise ValueError(f"RoIContext with {self.levels} levels needs a grid divisible by {2 ** self.levels}, got {tuple(x.shape[-2:])}")
        skips, y = [], x
        for down in self.down:
            y = down(y)
            skips.append(y)
        y = self.middle(y)
        for up, skip in zip(self.up, reversed(skips[:-1])):
            y = up(F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False) + skip)
        return x + F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
