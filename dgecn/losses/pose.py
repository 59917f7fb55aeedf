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

    With symmetries, the GT pose is replaced by the closest equivalent one: the minimum over
    ``(R_gt S_R, R_gt S_t + t_gt)``.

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
    # the min's value and gradient are those of the closest equivalent pose: find it without a
    # graph (S is 315 for a discretised continuous symmetry), then differentiate that one alone
    with torch.no_grad():
        best = (p_pred[:, None] - transform(points[:, None], R_gt_s, t_gt_s)).norm(dim=-1).mean(-1).argmin(dim=1)  # (N,)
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
