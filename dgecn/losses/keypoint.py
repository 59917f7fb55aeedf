"""L_k: the keypoint matching loss (paper section 3.4), and the confidence target."""

from __future__ import annotations

import torch

__all__ = ["confidence_loss", "heatmap_keypoints", "heatmap_loss", "heatmap_targets", "keypoint_error_sums", "keypoint_error_vs_centre", "keypoint_loss"]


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


def heatmap_targets(kp_gt: torch.Tensor, size: int, sigma: float) -> torch.Tensor:
    """The target distribution of ``extractor.keypoint_head=heatmap``: per keypoint a Gaussian of
    ``sigma`` cells on the ``size x size`` grid around its GT cell, the cell clamped into the grid
    (a keypoint outside the RoI is aimed at the border cell nearest it; the offset carries the rest).

    Args:
        kp_gt: ``(n, G, 2)`` grid cells (u, v; cell ``(i, j)``'s centre is ``(j, i)``).
        size: the grid's side ``R``; sigma: the Gaussian's standard deviation, cells.

    Returns:
        ``(n, G, R, R)`` >= 0, each keypoint's summing to 1.
    """
    u = torch.arange(size, device=kp_gt.device, dtype=kp_gt.dtype)
    c = kp_gt.clamp(0.0, size - 1.0)
    gx = -(u - c[..., 0:1]).square() / (2 * sigma**2)  # (n, G, R) over columns
    gy = -(u - c[..., 1:2]).square() / (2 * sigma**2)  # over rows
    logit = gy[..., :, None] + gx[..., None, :]  # (n, G, R, R)
    return logit.flatten(2).softmax(-1).view_as(logit)


def heatmap_keypoints(prob: torch.Tensor, kp_cells: torch.Tensor) -> torch.Tensor:
    """The keypoint a heatmap head estimates: the probability-weighted mean of the cells' own
    estimates (soft-argmax with per-cell offsets; differentiable in both).

    Args:
        prob: ``(n, G, R, R)`` each keypoint's distribution over the cells (sums to 1);
        kp_cells: ``(n, G, R, R, 2)`` each cell's estimate of the keypoint (its centre + offset), cells.

    Returns:
        ``(n, G, 2)`` grid cells.
    """
    return (prob[..., None] * kp_cells).flatten(2, 3).sum(2)


def heatmap_loss(logits: torch.Tensor, kp_cells: torch.Tensor, kp_gt: torch.Tensor, sigma: float,
                 weight: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """L_k of ``extractor.keypoint_head=heatmap``: where the keypoint is, as a distribution over
    the RoI's cells, and how far from a cell's centre.

    Args:
        logits: ``(n, G, R, R)`` the heatmap's logits (softmax over the cells);
        kp_cells: ``(n, G, R, R, 2)`` each cell's keypoint (its centre + offset), cells;
        kp_gt: ``(n, G, 2)`` cells; sigma: the target Gaussian's width, cells;
        weight: ``(n,)`` >= 0 per instance (0 = not counted), default all 1.

    Returns:
        ``(kl, offset)`` scalars: the KL divergence of the predicted distribution from
        ``heatmap_targets`` (nats; 0 when they agree), and the target-weighted distance of the
        cells' keypoints to the GT one (cells): each a weighted mean over instances and keypoints.
    """
    n, G, R = logits.shape[0], logits.shape[1], logits.shape[-1]
    w = logits.new_ones(n) if weight is None else weight.to(logits.dtype)
    if not bool(w.sum() > 0):
        zero = (logits * 0).sum() + (kp_cells * 0).sum()
        return zero, zero
    target = heatmap_targets(kp_gt, R, sigma).flatten(2)  # (n, G, RR)
    logp = logits.flatten(2).log_softmax(-1)
    kl = (target * (target.clamp_min(1e-12).log() - logp)).sum(-1)  # (n, G)
    dist = (kp_cells - kp_gt[:, :, None, None]).norm(dim=-1).flatten(2)  # (n, G, RR)
    off = (target * dist).sum(-1)
    norm = w.sum() * G
    return (kl * w[:, None]).sum() / norm, (off * w[:, None]).sum() / norm
