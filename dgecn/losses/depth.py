"""L_d: self-supervised depth from neighbour views (after Monodepth2, Godard et al. 2019), and a
supervised alternative. Written from the paper's definitions, not from Monodepth2's code.

- photometric error ``pe = 0.85 (1 - SSIM) / 2 + 0.15 |I_a - I_b|`` (3x3 SSIM, channel mean);
- each neighbour view is warped into the target view with the predicted depth and the known
  relative motion; per pixel the minimum error over the neighbours counts;
- auto-masking: a pixel counts only where that minimum is below the error of the unwarped
  neighbours (static pixels that a wrong depth would explain as well are ignored);
- smoothness: edge-aware first-order penalty on the mean-normalised disparity.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import backproject

__all__ = ["ssim_stats", "ssim_dissimilarity", "photometric_error", "warp_view", "unwarped_error", "photometric_loss", "smoothness_loss", "supervised_depth_loss"]


def _pad(t: torch.Tensor) -> torch.Tensor:
    return F.pad(t, (1, 1, 1, 1), mode="reflect")


def ssim_stats(y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The 3x3 windows' mean and variance of ``y (B, C, H, W)`` (reflection padded), both
    ``(B, C, H, W)``: the target view's half of ``ssim_dissimilarity``, computed once when it is
    compared with several views."""
    mu_y = F.avg_pool2d(_pad(y), 3, 1)
    return mu_y, F.avg_pool2d(_pad(y * y), 3, 1) - mu_y**2


def ssim_dissimilarity(x: torch.Tensor, y: torch.Tensor, y_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``(1 - SSIM) / 2`` over 3x3 windows (reflection padded), ``(B, C, H, W)`` in [0, 1].

    ``y_stats``: ``ssim_stats(y)`` when the caller has it (the same values; not computed again)."""
    mu_y, sy = ssim_stats(y) if y_stats is None else y_stats
    mu_x = F.avg_pool2d(_pad(x), 3, 1)
    sx = F.avg_pool2d(_pad(x * x), 3, 1) - mu_x**2
    sxy = F.avg_pool2d(_pad(x * y), 3, 1) - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sx + sy + c2))
    return ((1 - s) / 2).clamp(0, 1)


def photometric_error(pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.85,
                      target_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``(B, 1, H, W)``: ``alpha`` SSIM term + ``1 - alpha`` L1, averaged over channels
    (``target_stats``: ``ssim_stats(target)``, optional)."""
    l1 = (pred - target).abs().mean(1, keepdim=True)
    return alpha * ssim_dissimilarity(pred, target, target_stats).mean(1, keepdim=True) + (1 - alpha) * l1


def warp_view(source: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, T: torch.Tensor,
              source_valid: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthesise the target view from a source view.

    Args:
        source: ``(B, 3, H, W)`` the neighbour image; depth: ``(B, 1, H, W)`` target depth, metres;
        K: ``(B, 3, 3)`` (both views); T: ``(B, 4, 4)`` target-camera -> source-camera motion,
        ``X_src = T[:3, :3] X + T[:3, 3]``; source_valid: ``(B, 1, H, W)`` bool, the source
        pixels that hold an image (a rolled view's corners do not), or ``None`` for all.

    Returns:
        ``warped (B, 3, H, W)`` and ``valid (B, 1, H, W)`` (in front of the source camera and
        inside its image, on a valid source pixel).
    """
    B, _, H, W = depth.shape
    X = backproject(depth, K).flatten(2)  # (B, 3, HW)
    Xs = T[:, :3, :3] @ X + T[:, :3, 3:]
    z = Xs[:, 2:].clamp_min(1e-6)
    uv = (K @ (Xs / z))[:, :2]  # (B, 2, HW)
    u, v = uv[:, 0].reshape(B, H, W), uv[:, 1].reshape(B, H, W)
    grid = torch.stack((2 * u / (W - 1) - 1, 2 * v / (H - 1) - 1), -1)
    warped = F.grid_sample(source, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    valid = (Xs[:, 2].reshape(B, H, W) > 1e-6) & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1) & (depth[:, 0] > 0)
    if source_valid is not None:
        valid &= F.grid_sample(source_valid.to(source.dtype), grid, mode="nearest", padding_mode="zeros", align_corners=True)[:, 0] > 0.5
    return warped, valid[:, None]


def unwarped_error(rgb: torch.Tensor, nbr_rgb: torch.Tensor, nbr_valid: torch.Tensor,
                   target_stats: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
    """``(B, 1, H, W)``: auto-masking's reference, the per-pixel minimum photometric error of the
    neighbour views left unwarped (``inf`` where an image has none). It does not depend on the
    depth, so one computation serves every decoder. Shapes as in ``photometric_loss``."""
    B, S = nbr_valid.shape
    inf = torch.tensor(float("inf"), device=rgb.device, dtype=rgb.dtype)
    ident = torch.full_like(rgb[:, :1], float("inf"))
    for s in range(S):
        ok = nbr_valid[:, s].view(B, 1, 1, 1)
        ident = torch.minimum(ident, torch.where(ok, photometric_error(nbr_rgb[:, s], rgb, target_stats=target_stats), inf))
    return ident


def photometric_loss(
    rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, nbr_rgb: torch.Tensor, nbr_T: torch.Tensor, nbr_valid: torch.Tensor,
    automask: bool = True, ident: torch.Tensor | None = None, target_stats: tuple[torch.Tensor, torch.Tensor] | None = None,
    image_valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean over counted pixels of the per-pixel minimum photometric error over the neighbours.

    Args:
        rgb: ``(B, 3, H, W)`` in [0, 1]; depth ``(B, 1, H, W)`` metres; K ``(B, 3, 3)``;
        nbr_rgb: ``(B, S, 3, H, W)``; nbr_T: ``(B, S, 4, 4)``; nbr_valid: ``(B, S)`` bool.
        ident: ``unwarped_error(rgb, nbr_rgb, nbr_valid)`` when the caller scores several depths
            of the same views (computed here otherwise); target_stats: ``ssim_stats(rgb)``,
            likewise. Either gives the same loss as without it.
        image_valid: ``(B, 1, H, W)`` bool, the pixels that hold an image in the target and in
            its neighbours alike (a rolled training view and its neighbours, rolled by the same
            angle: ``datamodules.roll``); ``None`` = every pixel. A pixel counts only where it is
            valid and warps onto a valid neighbour pixel.

    Returns:
        scalar; 0 (with a gradient path) when no image has a neighbour.
    """
    B, S = nbr_valid.shape
    if target_stats is None:
        target_stats = ssim_stats(rgb)
    inf = torch.tensor(float("inf"), device=rgb.device, dtype=rgb.dtype)
    best = torch.full_like(depth, float("inf"))
    for s in range(S):
        ok = nbr_valid[:, s].view(B, 1, 1, 1)
        warped, valid = warp_view(nbr_rgb[:, s], depth, K, nbr_T[:, s], image_valid)
        e = photometric_error(warped, rgb, target_stats=target_stats)
        best = torch.minimum(best, torch.where(valid & ok, e, inf))
    count = torch.isfinite(best)
    if image_valid is not None:
        count &= image_valid
    if automask:
        count &= best < (unwarped_error(rgb, nbr_rgb, nbr_valid, target_stats) if ident is None else ident)
    if not count.any():
        return (depth * 0).sum()
    return best[count].mean()


def smoothness_loss(disp: torch.Tensor, rgb: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of the mean-normalised disparity ``(B, 1, H, W)``, scalar."""
    d = disp / disp.mean((2, 3), keepdim=True).clamp_min(1e-7)
    dx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (rgb[..., :, 1:] - rgb[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (rgb[..., 1:, :] - rgb[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def supervised_depth_loss(depth: torch.Tensor, gt: torch.Tensor, has_gt: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Mean ``|log depth - log gt|`` over pixels with GT depth (images with ``has_gt (B,)``), scalar.

    ``weight (B, 1, H, W)``, optional: each pixel's weight in the mean (e.g. more on the objects
    than on the background they stand on); ``None`` = every pixel alike."""
    m = (gt > 0) & has_gt.view(-1, 1, 1, 1)
    if not m.any():
        return (depth * 0).sum()
    err = (depth[m].clamp_min(1e-6).log() - gt[m].log()).abs()
    if weight is None:
        return err.mean()
    w = weight.to(err).expand_as(depth)[m]
    return (w * err).sum() / w.sum().clamp_min(1e-12)
