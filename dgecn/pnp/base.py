"""The PnP head interface: ``forward(corr) -> PoseEstimate``."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import torch
from torch import nn

from ..extractors.base import Correspondences

__all__ = ["PoseEstimate", "PnPHead"]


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
