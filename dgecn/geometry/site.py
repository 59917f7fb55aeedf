"""Scale-invariant translation (SITE, GDR-Net / CDPN).

For a square RoI with centre ``c = (c_x, c_y)`` and side ``s`` pixels that is resized to
``out_res`` pixels, the object origin projects to ``o = (o_x, o_y)`` and

``delta_x = (o_x - c_x) / s``, ``delta_y = (o_y - c_y) / s``, ``delta_z = t_z / r`` with
``r = out_res / s`` the zoom ratio.

``delta_z`` is the depth the object would have in the zoomed-in crop, so it does not depend on
where the object is in the image or how large the RoI is.
"""

from __future__ import annotations

import torch

from ._checks import check_last_dims
from .camera import project

__all__ = ["site_encode", "site_decode"]


def _check_roi(roi_center: torch.Tensor, roi_scale: torch.Tensor) -> None:
    check_last_dims("roi_center", roi_center, (2,))
    if roi_scale.shape != roi_center.shape[:-1]:
        raise ValueError(
            f"roi_scale must have shape {tuple(roi_center.shape[:-1])} (one side length per RoI), "
            f"got {tuple(roi_scale.shape)}"
        )


def site_encode(
    t: torch.Tensor, K: torch.Tensor, roi_center: torch.Tensor, roi_scale: torch.Tensor, out_res: float
) -> torch.Tensor:
    """Translation to SITE.

    Args:
        t: ``(*, 3)`` metres, ``t_z > 0``.
        K: ``(*, 3, 3)`` intrinsics of the full image.
        roi_center: ``(*, 2)`` pixels.
        roi_scale: ``(*,)`` side of the square RoI in pixels.
        out_res: side of the zoomed-in crop in pixels.

    Returns:
        ``(*, 3)`` ``(delta_x, delta_y, delta_z)``; ``delta_z`` in metres.
    """
    check_last_dims("t", t, (3,))
    _check_roi(roi_center, roi_scale)
    o = project(t[..., None, :], K)[..., 0, :]
    s = roi_scale[..., None]
    dxy = (o - roi_center) / s
    dz = t[..., 2:] * roi_scale[..., None] / out_res
    return torch.cat((dxy, dz), dim=-1)


def site_decode(
    site: torch.Tensor, K: torch.Tensor, roi_center: torch.Tensor, roi_scale: torch.Tensor, out_res: float
) -> torch.Tensor:
    """SITE ``(*, 3)`` back to translation ``(*, 3)`` in metres (inverse of ``site_encode``)."""
    check_last_dims("site", site, (3,))
    check_last_dims("K", K, (3, 3))
    _check_roi(roi_center, roi_scale)
    o = roi_center + site[..., :2] * roi_scale[..., None]
    tz = site[..., 2:] * out_res / roi_scale[..., None]
    ones = torch.ones_like(tz)
    ray = torch.linalg.solve(K, torch.cat((o, ones), dim=-1)[..., None])[..., 0]  # z = 1
    return ray * tz
