"""PointNet-like PnP of Single-Stage (Hu et al., CVPR 2020)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..extractors.base import Correspondences
from .clusters import ClusterFrame
from .decode import affine_rot6d
from .layers import masked_max, mlp
from .learned import LearnedPnPHead

__all__ = ["PointNetPnP"]


class PointNetPnP(LearnedPnPHead):
    """Single-Stage's PointNet-like PnP on the shared robust front end: a per-hypothesis MLP,
    a pool within each keypoint group, the groups concatenated in their fixed order, FC layers
    to the rotation and translation parameters that ``LearnedPnPHead`` decodes.

    Per-hypothesis input, in the cluster frame: 2D position (2), offset from its group's
    robust centre (2), membership (1), confidence (1) and the group's 3D point (3, relative to
    the instance's mean group point, in units of its RMS radius). The pool is robust: a max of
    the features scaled by the membership (Single-Stage's plain max was won by outliers 81 %
    of the time at initialisation) and a membership-weighted mean. Invariant to the order of
    hypotheses within a group; invalid hypotheses are excluded.

    Args:
        num_groups: ``G``, fixed (the keypoints' order matters, as in Single-Stage).
        hidden: width of the per-hypothesis MLP.
        num_layers: depth of the per-hypothesis MLP.
        fc: widths of the FC layers after pooling.
        norm: LayerNorm after every hidden linear layer (much faster, steadier training).
        **learned: ``LearnedPnPHead`` options (robust_init, rot6d, rot_init, translation, refine, ...).
    """

    def __init__(
        self, num_groups: int = 8, hidden: int = 128, num_layers: int = 3, fc: Sequence[int] = (512, 256), norm: bool = True, **learned
    ) -> None:
        super().__init__(**learned)
        if num_groups < 1:
            raise ValueError(f"pnp.num_groups must be >= 1, got {num_groups}")
        self.num_groups = num_groups
        self.point_mlp = mlp([9] + [hidden] * num_layers, norm=norm)
        self.fc = mlp([num_groups * 2 * hidden + 7, *fc], norm=norm)
        self.out = self.pose_output(fc[-1])

    def pooled(self, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
        """``(N, G, 2 hidden)`` the robust per-group codes."""
        if corr.num_groups != self.num_groups:
            raise ValueError(f"PointNetPnP was built for pnp.num_groups={self.num_groups} groups, got {corr.num_groups}")
        pos = frame.normalize(corr.x2d, corr.K)
        X = frame.X[:, :, None].expand(-1, -1, corr.num_hypotheses, -1)
        x = torch.cat((pos, pos - frame.uv[:, :, None], frame.member[..., None], corr.weight[..., None], X), dim=-1)
        f = self.point_mlp(x)  # >= 0 (ends in a ReLU)
        member = frame.member * corr.valid
        mx = masked_max(f * member[..., None], corr.valid, dim=2)
        wm = member * corr.weight
        wm = wm / wm.sum(2, keepdim=True).clamp_min(1e-12)
        return torch.cat((mx, torch.einsum("ngm,ngmc->ngc", wm, f)), -1)

    def regress(self, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
        g = self.pooled(corr, frame) * frame.gvalid[..., None]
        prior = affine_rot6d(frame, self.rot6d)
        h = self.fc(torch.cat((g.flatten(1), prior, frame.spread.log()[:, None]), -1))
        return self.out(h)
