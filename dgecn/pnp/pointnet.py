"""PointNet-like PnP of Single-Stage (Hu et al., CVPR 2020)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ..extractors.base import Correspondences
from .base import PnPHead, PoseEstimate, decode_allo6d_site

__all__ = ["PointNetPnP", "mlp"]


def mlp(dims: Sequence[int], last_activation: bool = True, norm: bool = False) -> nn.Sequential:
    """``Linear [-> LayerNorm] -> ReLU`` stack through ``dims`` (the last activation only if
    ``last_activation``). LayerNorm normalises each point's features on its own, so padding
    and the other hypotheses of a group never influence a hypothesis (unlike BatchNorm)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(dims) - 2:
            if norm:
                layers.append(nn.LayerNorm(b))
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class PointNetPnP(PnPHead):
    """Per-hypothesis MLP, max-pool within each keypoint group, groups concatenated in their
    fixed order, FC layers to an allocentric 6D rotation and a SITE translation.

    Per-hypothesis input: RoI-normalised 2D position (2), the group's 3D point (3, metres) and
    the confidence (1). Invariant to the order of hypotheses within a group; invalid
    hypotheses are excluded from the max-pool.

    Args:
        num_groups: ``G``, fixed (the keypoints' order matters, as in Single-Stage).
        hidden: width of the per-hypothesis MLP.
        num_layers: depth of the per-hypothesis MLP.
        fc: widths of the FC layers after pooling.
        norm: LayerNorm after every hidden linear layer (much faster, steadier training).
    """

    differentiable = True

    def __init__(
        self, num_groups: int = 8, hidden: int = 128, num_layers: int = 3, fc: Sequence[int] = (512, 256), norm: bool = True
    ) -> None:
        super().__init__()
        if num_groups < 1:
            raise ValueError(f"pnp.num_groups must be >= 1, got {num_groups}")
        self.num_groups = num_groups
        self.point_mlp = mlp([6] + [hidden] * num_layers, norm=norm)
        self.fc = mlp([num_groups * hidden, *fc], norm=norm)
        self.rot = nn.Linear(fc[-1], 6)
        self.trans = nn.Linear(fc[-1], 3)
        # start near the identity allocentric rotation and the RoI centre at unit SITE depth
        # (small random output weights: zero weights stall the layers below for many steps)
        with torch.no_grad():
            self.rot.weight.mul_(0.1)
            self.trans.weight.mul_(0.1)
            self.rot.bias.copy_(torch.tensor([1.0, 0, 0, 0, 1.0, 0]))
            self.trans.bias.copy_(torch.tensor([0.0, 0.0, 1.0]))

    def forward(self, corr: Correspondences) -> PoseEstimate:
        if corr.num_groups != self.num_groups:
            raise ValueError(f"PointNetPnP was built for pnp.num_groups={self.num_groups} groups, got {corr.num_groups}")
        x = torch.cat((corr.normalized_x2d(), corr.x3d, corr.weight[..., None]), dim=-1)  # (N,G,M,6)
        f = self.point_mlp(x)  # >= 0 (ends in a ReLU), so zeroing invalid hypotheses leaves the max
        if not bool(corr.valid.all()):  # of the valid ones unchanged, and an empty group pools to 0
            f = f.masked_fill(~corr.valid[..., None], 0.0)
        f = f.amax(dim=2)  # (N,G,H)
        h = self.fc(f.flatten(1))
        R, t = decode_allo6d_site(self.rot(h), self.trans(h), corr)
        return PoseEstimate(R=R, t=t, valid=torch.ones(R.shape[0], dtype=torch.bool, device=R.device))
