"""The PnP head interface: ``forward(corr) -> PoseEstimate``."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import torch
from torch import nn

from ..extractors.base import Correspondences
from ..geometry import allocentric_to_egocentric, rot6d_to_matrix, site_decode

__all__ = ["PoseEstimate", "PnPHead", "decode_allo6d_site"]


@dataclass
class PoseEstimate:
    """Egocentric model-to-camera poses of ``N`` instances.

    Attributes:
        R: ``(N, 3, 3)``.
        t: ``(N, 3)`` metres.
        valid: ``(N,)`` bool; ``False`` where the solver failed (R, t are then meaningless).
        score: ``(N,)`` detection scores (the BOP results' ``score``), or ``None`` (= 1).
    """

    R: torch.Tensor
    t: torch.Tensor
    valid: torch.Tensor
    score: torch.Tensor | None = None


class PnPHead(nn.Module, abc.ABC):
    """Base class of PnP heads. Subclasses implement ``forward(corr) -> PoseEstimate``.

    ``differentiable``: whether gradients flow from the pose to the correspondences/weights,
    so the pose loss can train the head (and an extractor in front of it).
    """

    differentiable: bool = True

    @abc.abstractmethod
    def forward(self, corr: Correspondences) -> PoseEstimate:
        """Estimate one pose per instance of ``corr``."""

    @property
    def has_weights(self) -> bool:
        return any(p.requires_grad for p in self.parameters())


def decode_allo6d_site(rot6d: torch.Tensor, site: torch.Tensor, corr: Correspondences) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn a learned head's raw outputs into an egocentric pose.

    Args:
        rot6d: ``(N, 6)`` allocentric rotation, 6D representation.
        site: ``(N, 3)`` SITE ``(delta_x, delta_y, delta_z)`` relative to the RoI of ``corr``.

    Returns:
        ``R (N, 3, 3)`` egocentric, ``t (N, 3)`` metres.
    """
    t = site_decode(site, corr.K, corr.roi_center, corr.roi_scale, corr.site_out_res)
    R = allocentric_to_egocentric(rot6d_to_matrix(rot6d), t)
    return R, t
