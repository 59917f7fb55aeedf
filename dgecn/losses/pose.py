"""L_p: the point-matching pose loss (PoseCNN / DeepIM), optionally symmetry-aware."""

from __future__ import annotations

import torch

from ..geometry import project, transform

__all__ = ["point_matching_loss", "reprojection_loss"]


def point_matching_loss(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    sym_R: torch.Tensor | None = None,
    sym_t: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean distance of model points under the predicted and the GT pose (paper eq. L_p).

    With symmetries, the GT pose is replaced by the closest equivalent one among
    ``(R_gt S_R, R_gt S_t + t_gt)``: the one at the smallest RMS point distance, found in closed
    form from the points' first and second moments (``O(S)``, not ``O(S P)``: a discretised
    continuous symmetry has hundreds of equivalents), and the loss is the mean distance to it.

    Args:
        R_pred, R_gt: ``(N, 3, 3)``; t_pred, t_gt: ``(N, 3)`` metres.
        points: ``(N, P, 3)`` model points (e.g. the 3D keypoints), metres.
        sym_R: ``(N, S, 3, 3)``; sym_t: ``(N, S, 3)`` metres (identity included), or ``None``.

    Returns:
        ``(N,)`` metres.
    """
    p_pred = transform(points, R_pred, t_pred)  # (N, P, 3)
    if sym_R is None:
        return (p_pred - transform(points, R_gt, t_gt)).norm(dim=-1).mean(-1)
    R_gt_s = R_gt[:, None] @ sym_R  # (N, S, 3, 3)
    t_gt_s = (R_gt[:, None] @ sym_t[..., None])[..., 0] + t_gt[:, None]
    with torch.no_grad():  # mean_p |A p + b|^2 = tr(A M2 A^T) + 2 b^T A m1 + |b|^2 per equivalent
        A = R_pred[:, None] - R_gt_s  # (N, S, 3, 3)
        b = t_pred[:, None] - t_gt_s  # (N, S, 3)
        m1 = points.mean(1)  # (N, 3)
        M2 = points.transpose(1, 2) @ points / points.shape[1]  # (N, 3, 3)
        msd = ((A @ M2[:, None]) * A).sum((-2, -1)) + 2 * (b * (A @ m1[:, None, :, None])[..., 0]).sum(-1) + b.square().sum(-1)
        best = msd.argmin(dim=1)  # (N,)
    rows = torch.arange(best.shape[0], device=best.device)
    return (p_pred - transform(points, R_gt_s[rows, best], t_gt_s[rows, best])).norm(dim=-1).mean(-1)


def reprojection_loss(
    R_pred: torch.Tensor, t_pred: torch.Tensor, R_gt: torch.Tensor, t_gt: torch.Tensor, points: torch.Tensor, K: torch.Tensor
) -> torch.Tensor:
    """Mean pixel distance of model points projected with the predicted and the GT pose
    (BPnP's keypoint loss).

    Args:
        R_pred, R_gt: ``(N, 3, 3)``; t_pred, t_gt: ``(N, 3)`` metres; points ``(N, P, 3)``
        metres; K ``(N, 3, 3)``.

    Returns:
        ``(N,)`` pixels.
    """
    uv = project(transform(points, R_pred, t_pred), K)
    uv_gt = project(transform(points, R_gt, t_gt), K)
    return (uv - uv_gt).norm(dim=-1).mean(-1)
