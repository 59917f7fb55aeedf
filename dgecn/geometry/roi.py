"""Square RoIs of object instances: boxes, crops by ``grid_sample``, cell positions.

A RoI is a square of ``side`` pixels centred at ``center``; its ``out x out`` crop maps image
point ``x`` to ``out (x - x1) / side`` with ``x1 = center - side / 2`` (OpenCV's pixel-centre
convention, the same map as ``datamodules.crops.crop_affine`` and ``crop_intrinsics``), so
crop pixel ``u`` shows image point ``x1 + u side / out``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .camera import crop_intrinsics

__all__ = ["roi_box", "roi_intrinsics", "roi_cell_to_image", "crop_rois"]


def roi_box(center: torch.Tensor, side: torch.Tensor) -> torch.Tensor:
    """``(n, 4)`` ``(x1, y1, x2, y2)`` pixels of RoIs ``center (n, 2)``, ``side (n,)``."""
    half = side[:, None] / 2
    return torch.cat((center - half, center + half), -1)


def roi_intrinsics(K: torch.Tensor, center: torch.Tensor, side: torch.Tensor, out: int) -> torch.Tensor:
    """``(n, 3, 3)`` intrinsics of the ``out x out`` crops of the RoIs (``K (n, 3, 3)``)."""
    return crop_intrinsics(K, roi_box(center, side), (out, out))


def roi_cell_to_image(uv: torch.Tensor, center: torch.Tensor, side: torch.Tensor, out: int) -> torch.Tensor:
    """Crop pixels ``uv (n, ..., 2)`` of ``out x out`` crops -> image pixels, ``(n, ..., 2)``."""
    shape = (uv.shape[0],) + (1,) * (uv.dim() - 2)
    x1 = (center - side[:, None] / 2).reshape(*shape, 2)
    return x1 + uv * (side / out).reshape(*shape, 1)


def crop_rois(images: torch.Tensor, image_index: torch.Tensor, center: torch.Tensor, side: torch.Tensor, out: int,
              mode: str = "bilinear", stride: float = 1.0) -> torch.Tensor:
    """Crop and resize RoIs from a batch of images or maps (differentiable in ``images``).

    Args:
        images: ``(B, C, H, W)``; image_index: ``(n,)`` which image each RoI is in;
        center: ``(n, 2)`` image pixels; side: ``(n,)`` image pixels; out: crop size; mode:
        ``bilinear`` or ``nearest``; stride: image pixels per cell of ``images`` (a feature
        map at stride s: its cell i covers image pixels [s i, s (i + 1)), so image point x sits
        at (x + 0.5) / s - 0.5). Outside the map is 0.

    Returns:
        ``(n, C, out, out)``.
    """
    n = center.shape[0]
    B, C, H, W = images.shape
    u = torch.arange(out, dtype=center.dtype, device=center.device)
    grid_uv = torch.stack(torch.meshgrid(u, u, indexing="xy"), -1).expand(n, out, out, 2)  # (n, out, out, (u, v))
    xy = roi_cell_to_image(grid_uv, center, side, out)
    if stride != 1.0:
        xy = (xy + 0.5) / stride - 0.5
    scale = torch.tensor([2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)], dtype=xy.dtype, device=xy.device)
    grid = xy * scale - 1.0
    return F.grid_sample(images[image_index], grid.to(images.dtype), mode=mode, padding_mode="zeros", align_corners=True)
