"""Patch-PnP of GDR-Net (Wang et al., CVPR 2021), and the dense form it reads.

GDR-Net's Patch-PnP reads dense 2D-3D correspondence maps of the zoom-in RoI with three
``conv 3x3 stride 2 -> GroupNorm(32) -> ReLU`` blocks of 128 channels, flattens, and regresses
the allocentric 6D rotation and the SITE translation through ``FC 1024 -> FC 256`` with
LeakyReLU(0.1).

Dense extractors give ``Correspondences.maps``/``mask`` themselves. For sparse hypotheses (the
sphere benchmark, keypoint voting) ``splat_hypotheses`` builds the dense form: the hypotheses
are splatted bilinearly onto a ``size x size`` grid over ``extent`` units of the cluster frame
(``clusters.py``: centred on the object's keypoint clusters, scaled by their spread), one
channel pair per group (its mass, the confidence times the robust membership, normalised per
group, and the group's mean confidence in the cell), plus two channels of the cells'
coordinates and an occupancy mask. Bilinear splatting keeps sub-cell positions, so the maps
are differentiable in ``x2d`` and ``weight``. The head then decodes through
``LearnedPnPHead`` like the others.
"""

from __future__ import annotations

import torch
from torch import nn

from ..extractors.base import Correspondences
from .clusters import ClusterFrame
from .decode import affine_rot6d
from .learned import LearnedPnPHead

__all__ = ["PatchPnP", "splat_hypotheses"]


def splat_hypotheses(
    corr: Correspondences, size: int = 64, extent: float = 1.5, pos: torch.Tensor | None = None, mass_weight: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense form of sparse hypotheses.

    Args:
        corr: ``G`` groups of ``M`` hypotheses per instance.
        size: grid cells per side.
        extent: the grid covers ``extent`` units of ``pos`` (by default ``extent`` x the RoI
            side), centred on 0.
        pos: ``(N, G, M, 2)`` the hypotheses' positions, default ``corr.normalized_x2d()``.
        mass_weight: ``(N, G, M)`` the weights splatted as mass, default ``corr.weight``.

    Returns:
        ``maps (N, 2G + 3, size, size)``: per group (mass, mean confidence), then the cells'
        RoI-normalised ``(x, y)`` and the occupancy mask; ``mask (N, size, size)`` bool
        (a cell received any hypothesis). Hypotheses outside the grid are dropped.
    """
    N, G, M = corr.num_instances, corr.num_groups, corr.num_hypotheses
    dev, dt = corr.x2d.device, corr.x2d.dtype
    # continuous grid coordinates: cell c covers [c, c+1), its centre is at c + 0.5
    pos = corr.normalized_x2d() if pos is None else pos
    g = (pos / extent + 0.5) * size - 0.5  # (N, G, M, 2)
    w = (corr.weight if mass_weight is None else mass_weight) * corr.valid  # (N, G, M)
    x0 = g.floor()
    frac = g - x0
    x0 = x0.long()
    mass = torch.zeros(N * G, size * size, device=dev, dtype=dt)
    conf = torch.zeros_like(mass)
    cnt = torch.zeros_like(mass)
    for dx in (0, 1):
        for dy in (0, 1):
            cx, cy = x0[..., 0] + dx, x0[..., 1] + dy
            bw = (frac[..., 0] if dx else 1 - frac[..., 0]) * (frac[..., 1] if dy else 1 - frac[..., 1])
            inside = (cx >= 0) & (cx < size) & (cy >= 0) & (cy < size) & corr.valid
            flat = (cy.clamp(0, size - 1) * size + cx.clamp(0, size - 1)).view(N * G, M)
            bw = (bw * inside).view(N * G, M)
            mass.scatter_add_(1, flat, bw * w.view(N * G, M))
            cnt.scatter_add_(1, flat, bw)
            conf.scatter_add_(1, flat, bw * corr.weight.view(N * G, M))
    total = w.view(N * G, M).sum(1, keepdim=True).clamp_min(1e-12)
    mass = mass / total * 16.0  # sums to 16 over the grid: O(1) values for a compact cluster
    conf = conf / cnt.clamp_min(1e-6)
    per_group = torch.stack((mass, conf), 1).view(N, G * 2, size, size)
    occupied = (cnt.view(N, G, size, size) > 1e-6).any(1)
    lin = (torch.arange(size, device=dev, dtype=dt) + 0.5) / size - 0.5
    yy, xx = torch.meshgrid(lin * extent, lin * extent, indexing="ij")
    coords = torch.stack((xx, yy))[None].expand(N, -1, -1, -1)
    maps = torch.cat((per_group, coords, occupied[:, None].to(dt)), 1)
    return maps, occupied


class PatchPnP(LearnedPnPHead):
    """GDR-Net's Patch-PnP.

    Args:
        num_groups: ``G`` of the sparse form (the dense form then has ``2G + 3`` channels);
            ignored when the extractor gives ``maps``.
        in_channels: channels of the extractor's ``maps``; ``None`` = the splatted sparse form.
        size, extent: grid of ``splat_hypotheses`` (GDR-Net reads 64x64 maps); ``extent`` in
            cluster-frame units (1 = the RMS distance of the cluster centres from their mean).
        channels: width of the three conv blocks.
        fc: the two FC widths.
        **learned: ``LearnedPnPHead`` options (robust_init, rot6d, rot_init, translation, refine, ...).
    """

    def __init__(
        self,
        num_groups: int = 8,
        in_channels: int | None = None,
        size: int = 64,
        extent: float = 5.0,
        channels: int = 128,
        fc: tuple[int, int] = (1024, 256),
        **learned,
    ) -> None:
        super().__init__(**learned)
        if size % 8 != 0:
            raise ValueError(f"pnp.size must be a multiple of 8 (three stride-2 convs), got {size}")
        if channels % 32 != 0:
            raise ValueError(f"pnp.channels must be a multiple of 32 (GroupNorm(32)), got {channels}")
        self.num_groups, self.size, self.extent = num_groups, size, extent
        self.in_channels = in_channels if in_channels is not None else 2 * num_groups + 3
        self.read_maps = in_channels is not None
        layers: list[nn.Module] = []
        c_in = self.in_channels
        for _ in range(3):
            layers += [nn.Conv2d(c_in, channels, 3, stride=2, padding=1), nn.GroupNorm(32, channels), nn.ReLU(inplace=True)]
            c_in = channels
        self.conv = nn.Sequential(*layers)
        flat = channels * (size // 8) ** 2
        self.fc = nn.Sequential(
            nn.Linear(flat, fc[0]), nn.LeakyReLU(0.1, inplace=True), nn.Linear(fc[0], fc[1]), nn.LeakyReLU(0.1, inplace=True)
        )
        self.fc2 = nn.Sequential(nn.Linear(fc[1] + 7, fc[1]), nn.LeakyReLU(0.1, inplace=True))  # + the rotation prior, log size
        self.out = self.pose_output(fc[1])

    def dense_form(self, corr: Correspondences, frame: ClusterFrame | None = None) -> torch.Tensor:
        """``(N, C, size, size)`` the maps this head reads."""
        if self.read_maps:
            if corr.maps is None:
                raise ValueError(f"PatchPnP was built with pnp.in_channels={self.in_channels} but the extractor gives no maps")
            maps = corr.maps
            if corr.mask is not None:
                maps = maps * corr.mask[:, None].to(maps.dtype)
            if maps.shape[1] != self.in_channels:
                raise ValueError(f"PatchPnP expects {self.in_channels} map channels (pnp.in_channels), got {maps.shape[1]}")
            if maps.shape[-2:] != (self.size, self.size):
                maps = nn.functional.interpolate(maps, size=(self.size, self.size), mode="bilinear", align_corners=False)
            return maps
        if corr.num_groups != self.num_groups:
            raise ValueError(f"PatchPnP was built for pnp.num_groups={self.num_groups} groups, got {corr.num_groups}")
        frame = self.frame(corr) if frame is None else frame
        pos = frame.normalize(corr.x2d, corr.K)
        return splat_hypotheses(corr, self.size, self.extent, pos=pos, mass_weight=corr.weight * frame.member)[0]

    def regress(self, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
        h = self.fc(self.conv(self.dense_form(corr, frame)).flatten(1))
        h = self.fc2(torch.cat((h, affine_rot6d(frame, self.rot6d), frame.spread.log()[:, None]), -1))
        return self.out(h)
