"""Monocular depth with the depth refinement network (DRN, paper section 3.1).

A Monodepth2-style encoder-decoder written from the description in Godard et al. (ICCV 2019),
not from its code (non-commercial licence): the encoder is the shared ResNet, each decoder
upsamples from stride 32 with skip connections and 3x3 ELU convolutions to a sigmoid
disparity at stride 2, mapped to depth in ``[min_depth, max_depth]`` by Monodepth2's
``1 / (1 / max + (1 / min - 1 / max) disp)``.

DRN (our reading; the paper gives no threshold and the authors' release has no DRN): two such
decoders D_A and D_B; a pixel is uncertain where they disagree by more than ``tau`` relative
to their mean, ``|D_A - D_B| / ((D_A + D_B) / 2) > tau``. The depth handed on is their mean,
with the uncertain pixels removed (``drn=remove``: depth 0 = unknown, the paper's choice),
replaced by the mean of the certain depths of the image (``drn=mean``) or kept (``drn=off``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["DepthDecoder", "DepthNet", "disparity_to_depth", "drn_refine"]


def disparity_to_depth(disp: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Sigmoid disparity in [0, 1] -> depth in ``[min_depth, max_depth]`` metres (Monodepth2's map)."""
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (lo + (hi - lo) * disp)


def drn_refine(depth_a: torch.Tensor, depth_b: torch.Tensor, tau: float, mode: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Combine the two decoders' depths ``(B, 1, H, W)``.

    Returns:
        ``depth (B, 1, H, W)`` metres (0 = removed) and ``uncertain (B, 1, H, W)`` bool.
    """
    if mode not in ("remove", "mean", "off"):
        raise ValueError(f"extractor.depth.drn must be remove|mean|off, got {mode!r}")
    mean = 0.5 * (depth_a + depth_b)
    uncertain = (depth_a - depth_b).abs() > tau * mean
    if mode == "off":
        return mean, torch.zeros_like(uncertain)
    if mode == "remove":
        return mean.masked_fill(uncertain, 0.0), uncertain
    certain = (~uncertain).to(mean.dtype)
    fill = (mean * certain).sum((1, 2, 3), keepdim=True) / certain.sum((1, 2, 3), keepdim=True).clamp_min(1.0)
    return torch.where(uncertain, fill.expand_as(mean), mean), uncertain


class _ConvELU(nn.Sequential):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(nn.ReflectionPad2d(1), nn.Conv2d(cin, cout, 3), nn.ELU(inplace=True))


class DepthDecoder(nn.Module):
    """Upsampling decoder with skips: ``[C2..C5]`` (strides 4-32) -> disparity ``(B, 1, H/2, W/2)``.

    Args:
        in_channels: the backbone stages' channels.
        channels: the decoder widths at strides 32, 16, 8, 4, 2 (Monodepth2: 256, 128, 64, 32, 16).
    """

    def __init__(self, in_channels: Sequence[int], channels: Sequence[int] = (128, 64, 32, 32, 16)) -> None:
        super().__init__()
        skips = list(reversed(in_channels[:-1])) + [0]  # C4, C3, C2 at strides 16, 8, 4; none at 2
        self.up = nn.ModuleList()
        self.fuse = nn.ModuleList()
        cin = in_channels[-1]
        for cout, skip in zip(channels[1:], skips):
            self.up.append(_ConvELU(cin, cout))
            self.fuse.append(_ConvELU(cout + skip, cout))
            cin = cout
        self.out = nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(cin, 1, 3))

    def forward(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        x = feats[-1]
        skips = list(reversed(feats[:-1])) + [None]
        for up, fuse, skip in zip(self.up, self.fuse, skips):
            # to the skip's size (image sides need not be multiples of 32), else x2
            size = skip.shape[-2:] if skip is not None else (2 * x.shape[-2], 2 * x.shape[-1])
            x = F.interpolate(up(x), size=size, mode="nearest")
            if skip is not None:
                x = torch.cat((x, skip), 1)
            x = fuse(x)
        return torch.sigmoid(self.out(x))


class DepthNet(nn.Module):
    """Two decoders on the shared encoder's features, the DRN on top.

    ``forward(feats, size) -> {"depth_a", "depth_b", "depth", "uncertain", "disp_a", "disp_b"}``
    at the image size ``size = (H, W)`` (the decoders' stride-2 output upsampled bilinearly).
    """

    def __init__(self, in_channels: Sequence[int], min_depth: float = 0.1, max_depth: float = 3.0, tau: float = 0.1,
                 drn: str = "remove", channels: Sequence[int] = (128, 64, 32, 32, 16)) -> None:
        super().__init__()
        if not 0 < min_depth < max_depth:
            raise ValueError(f"extractor.depth: need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
        if tau <= 0:
            raise ValueError(f"extractor.depth.tau must be > 0, got {tau}")
        drn_refine(torch.ones(1, 1, 1, 1), torch.ones(1, 1, 1, 1), tau, drn)  # validates drn
        self.decoder_a = DepthDecoder(in_channels, channels)
        self.decoder_b = DepthDecoder(in_channels, channels)
        self.min_depth, self.max_depth, self.tau, self.drn = float(min_depth), float(max_depth), float(tau), drn

    def forward(self, feats: Sequence[torch.Tensor], size: tuple[int, int]) -> dict[str, torch.Tensor]:
        out = {}
        for name, dec in (("a", self.decoder_a), ("b", self.decoder_b)):
            disp = F.interpolate(dec(feats), size=size, mode="bilinear", align_corners=False)
            out[f"disp_{name}"] = disp
            out[f"depth_{name}"] = disparity_to_depth(disp, self.min_depth, self.max_depth)
        out["depth"], out["uncertain"] = drn_refine(out["depth_a"], out["depth_b"], self.tau, self.drn)
        return out
