"""L_s: the focal loss (Lin et al. 2017) on the segmentation."""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["focal_loss"]


def focal_loss(logits: torch.Tensor, target: torch.Tensor, gamma: float = 2.0, ignore: torch.Tensor | None = None) -> torch.Tensor:
    """Multi-class focal loss ``-(1 - p_t)^gamma log p_t``, mean over the counted pixels.

    Args:
        logits: ``(B, C, h, w)``; target: ``(B, h, w)`` class indices; ignore: ``(B, h, w)`` bool
            pixels not counted, or ``None``.
    """
    logp = F.log_softmax(logits, 1).gather(1, target[:, None]).squeeze(1)
    loss = -((1 - logp.exp()) ** gamma) * logp
    if ignore is not None:
        keep = ~ignore
        return loss[keep].mean() if keep.any() else (logits * 0).sum()
    return loss.mean()
