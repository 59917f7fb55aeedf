"""The datamodule's per-instance dense targets (GDR-Net's xyz map, the visible mask, the surface
regions) brought to an extractor's RoI grid."""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["pool_dense_targets"]


def pool_dense_targets(xyz: torch.Tensor, mask: torch.Tensor, regions: torch.Tensor, has_mask: torch.Tensor,
                       out_size: int, owner: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The targets on an ``out_size`` grid.

    Args:
        xyz: ``(n, 3, S, S)`` model-frame metres per cell of the datamodule's ``data.out_size``
            grid ``S`` (0 = unknown); mask: ``(n, S, S)`` bool, the visible mask; regions:
            ``(n, S, S)`` long surface-region labels (-1 = none); has_mask: ``(n,)`` bool, the
            instances whose mask is known.
        out_size: the extractor's grid ``R``; ``S`` must equal it or be a multiple of it.
        owner: the option that asks for these targets, named in the error.

    Returns:
        ``xyz (n, 3, R, R)`` (the mean of the known cells each coarse cell covers), ``mask (n,
        R, R)`` bool (at least half covered, a region label at its centre, the mask known) and
        ``regions (n, R, R)`` (the label at each coarse cell's centre).
    """
    S, R = xyz.shape[-1], int(out_size)
    if bool((mask & has_mask.view(-1, 1, 1)).any()) and not bool(xyz.abs().amax() > 0):
        raise ValueError(f"{owner} trains on the datamodule's xyz maps, and this batch's visible instances have none "
                         "(data.xyz_maps=off? use auto|depth|render)")
    if S == R:
        return xyz, mask & has_mask.view(-1, 1, 1), regions
    if S % R:
        raise ValueError(f"{owner}: data.out_size ({S}) must be a multiple of extractor.out_size ({R}) for its xyz / region targets")
    f = S // R
    known = (xyz.abs().sum(1, keepdim=True) > 0).to(xyz.dtype)
    xyz_r = F.avg_pool2d(xyz * known, f) / F.avg_pool2d(known, f).clamp_min(1e-6)
    mask_r = F.avg_pool2d(mask[:, None].to(xyz.dtype), f)[:, 0] >= 0.5
    regions_r = regions[:, f // 2 :: f, f // 2 :: f]
    return xyz_r, mask_r & (regions_r >= 0) & has_mask.view(-1, 1, 1), regions_r
