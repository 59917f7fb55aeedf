"""Pinhole camera functions (OpenCV convention: pixel ``(u, v)`` at integer coordinates sees
the ray through ``K^-1 (u, v, 1)``; ``u`` is the column, ``v`` the row)."""

from __future__ import annotations

import torch

from ._checks import check_last_dims

__all__ = ["transform", "project", "perspective_divide", "backproject", "crop_intrinsics"]


def transform(points: torch.Tensor, R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Rigid transform ``R p + t``.

    Args:
        points: ``(*, N, 3)`` metres.
        R: ``(*, 3, 3)``.
        t: ``(*, 3)`` metres.

    Returns:
        ``(*, N, 3)`` metres.
    """
    check_last_dims("points", points, (3,))
    check_last_dims("R", R, (3, 3))
    check_last_dims("t", t, (3,))
    return points @ R.transpose(-1, -2) + t[..., None, :]


def project(points: torch.Tensor, K: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Perspective projection of camera-frame points to pixels.

    Args:
        points: ``(*, N, 3)`` camera-frame points, metres.
        K: ``(*, 3, 3)`` intrinsics (broadcast over ``*``).
        eps: ``|z|`` is clamped to at least this (sign kept) to avoid division by zero; points
            behind the camera (``z < 0``) project through the centre, mirrored, as in OpenCV.

    Returns:
        ``(*, N, 2)`` pixel coordinates ``(u, v)``.
    """
    check_last_dims("points", points, (3,))
    check_last_dims("K", K, (3, 3))
    return perspective_divide(points @ K.transpose(-1, -2), eps)


def perspective_divide(uvw: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``(u, v) / w`` of homogeneous image points ``uvw (*, 3)`` (``K p`` for a camera-frame
    ``p``), ``|w|`` clamped to at least ``eps`` (sign kept) as in ``project``.

    Returns:
        ``(*, 2)`` pixel coordinates.
    """
    check_last_dims("uvw", uvw, (3,))
    z = uvw[..., 2:]
    z = torch.where(z.abs() < eps, torch.full_like(z, eps) * torch.where(z < 0, -1.0, 1.0), z)
    return uvw[..., :2] / z


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Lift a depth map to a camera-frame point map.

    Args:
        depth: ``(B, 1, H, W)`` z-depth in metres (0 = unknown gives the point 0).
        K: ``(B, 3, 3)``.

    Returns:
        ``(B, 3, H, W)`` points ``depth * K^-1 (u, v, 1)`` in metres.
    """
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must have shape (B, 1, H, W), got {tuple(depth.shape)}")
    if K.shape != (depth.shape[0], 3, 3):
        raise ValueError(f"K must have shape ({depth.shape[0]}, 3, 3), got {tuple(K.shape)}")
    B, _, H, W = depth.shape
    v, u = torch.meshgrid(
        torch.arange(H, dtype=depth.dtype, device=depth.device),
        torch.arange(W, dtype=depth.dtype, device=depth.device),
        indexing="ij",
    )
    pix = torch.stack((u, v, torch.ones_like(u)), dim=0).reshape(1, 3, H * W)
    rays = torch.linalg.inv(K) @ pix  # (B, 3, HW)
    return (rays * depth.reshape(B, 1, H * W)).reshape(B, 3, H, W)


def crop_intrinsics(K: torch.Tensor, box: torch.Tensor, out_size: tuple[int, int]) -> torch.Tensor:
    """Intrinsics of a crop-and-resize.

    The crop maps image point ``(u, v)`` to ``(sx (u - x1), sy (v - y1))`` with
    ``sx = out_w / (x2 - x1)``, ``sy = out_h / (y2 - y1)``: the box corner ``(x1, y1)`` goes to
    ``(0, 0)`` and ``(x2, y2)`` to ``(out_w, out_h)``. A crop written with this map (e.g. by
    ``affine_grid``) sees each 3D point where ``project(., K_crop)`` puts it.

    Args:
        K: ``(*, 3, 3)``.
        box: ``(*, 4)`` ``(x1, y1, x2, y2)`` in pixels, ``x2 > x1``, ``y2 > y1``.
        out_size: ``(out_w, out_h)`` in pixels.

    Returns:
        ``(*, 3, 3)`` ``K_crop``.
    """
    check_last_dims("K", K, (3, 3))
    check_last_dims("box", box, (4,))
    out_w, out_h = out_size
    w = box[..., 2] - box[..., 0]
    h = box[..., 3] - box[..., 1]
    if (w <= 0).any() or (h <= 0).any():
        raise ValueError("box must satisfy x2 > x1 and y2 > y1")
    sx, sy = out_w / w, out_h / h
    A = torch.zeros(box.shape[:-1] + (3, 3), dtype=K.dtype, device=K.device)
    A[..., 0, 0] = sx
    A[..., 0, 2] = -sx * box[..., 0]
    A[..., 1, 1] = sy
    A[..., 1, 2] = -sy * box[..., 1]
    A[..., 2, 2] = 1.0
    return A @ K
