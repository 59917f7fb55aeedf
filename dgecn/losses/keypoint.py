"""L_k: the keypoint matching loss (paper section 3.4), and the confidence target."""

from __future__ import annotations

import torch

__all__ = ["keypoint_loss", "confidence_loss", "keypoint_error_vs_centre", "keypoint_error_sums"]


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


def keypoint_error_sums(kp_pred: torch.Tensor, kp_gt: torch.Tensor, centre_gt: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per instance, the two sums of ``keypoint_error_vs_centre``: ``(err, base)``, each ``(n,)``
    in the units of ``kp_gt``, so a ratio over several batches or one object is ``err.sum() /
    base.sum()`` of the rows it covers (not a mean of per-batch ratios).

    Args: as ``keypoint_error_vs_centre``.
    """
    err = (kp_pred - kp_gt[:, :, None, None]).norm(dim=-1)  # (n, G, R, R)
    base = (centre_gt[:, None] - kp_gt).norm(dim=-1)[:, :, None, None].expand_as(err)
    m = mask[:, None].expand_as(err)
    zero = err.new_zeros(())
    return torch.where(m, err, zero).flatten(1).sum(1), torch.where(m, base, zero).flatten(1).sum(1)


def keypoint_error_vs_centre(kp_pred: torch.Tensor, kp_gt: torch.Tensor, centre_gt: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """A diagnostic, not a loss: L_k's distance relative to that of the pose-blind answer which
    puts every keypoint at the projection of the object's centre.

    About 1: the head has learned where the object is but not how it is turned; it falls
    towards 0 as the keypoints become exact. (L_k alone cannot tell the two apart: it scales
    with the object's size in the grid.)

    Args:
        kp_pred: ``(n, G, R, R, 2)``; kp_gt: ``(n, G, 2)``; centre_gt: ``(n, 2)``, same units;
        mask: ``(n, R, R)`` the cells that predict.

    Returns:
        scalar: ``sum ||kp_ij - kp_i*|| / sum ||c* - kp_i*||`` over the same cells and keypoints
        (0 when no cell predicts).
    """
    if not mask.any():
        return (kp_pred * 0).sum()
    err, base = keypoint_error_sums(kp_pred, kp_gt, centre_gt, mask)
    return err.sum() / base.sum().clamp_min(1e-6)
