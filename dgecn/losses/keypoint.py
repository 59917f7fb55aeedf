"""L_k: the keypoint matching loss (paper section 3.4), and the confidence target."""

from __future__ import annotations

import torch

__all__ = ["keypoint_loss", "confidence_loss"]


def keypoint_loss(kp_pred: torch.Tensor, kp_gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean distance of every predicted 2D hypothesis to its GT keypoint.

    Args:
        kp_pred: ``(n, G, R, R, 2)`` per cell and keypoint; kp_gt: ``(n, G, 2)`` (same units);
        mask: ``(n, R, R)`` the cells that predict (inside the object).

    Returns:
        scalar: ``1/M sum_ij ||kp_ij - kp_i*||`` over the M counted hypotheses.
    """
    err = (kp_pred - kp_gt[:, :, None, None]).norm(dim=-1)  # (n, G, R, R)
    m = mask[:, None].expand_as(err)
    return err[m].mean() if m.any() else (kp_pred * 0).sum()


def confidence_loss(conf: torch.Tensor, kp_pred: torch.Tensor, kp_gt: torch.Tensor, mask: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """L1 between the confidence ``(n, G, R, R)`` in [0, 1] and ``exp(-err / scale)`` of the
    (detached) hypothesis error, over the mask cells (SegDriven's confidence target)."""
    err = (kp_pred.detach() - kp_gt[:, :, None, None]).norm(dim=-1)
    m = mask[:, None].expand_as(err)
    return (conf - torch.exp(-err / scale))[m].abs().mean() if m.any() else (conf * 0).sum()
