"""Zoom-in crops of object instances (CDPN / GDR-Net) and their intrinsics.

A crop is the square ``side x side`` box centred at ``center`` resized to ``out x out``. It
maps image point ``(u, v)`` to ``s (u - x1, v - y1)`` with ``s = out / side`` and
``(x1, y1) = center - side / 2``: the affine ``A`` below, applied identically to the image
(``cv2.warpAffine``) and to the intrinsics (``K_crop = A K``), so a 3D point projected with
``K_crop`` lands where the crop put its pixel.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["crop_affine", "crop_image", "dynamic_zoom_in", "xywh_to_center_side"]


def xywh_to_center_side(bbox: np.ndarray, pad_scale: float = 1.5) -> tuple[np.ndarray, float]:
    """Box ``(x, y, w, h)`` pixels -> its centre ``(2,)`` and the square side ``pad_scale * max(w, h)``."""
    x, y, w, h = (float(v) for v in bbox)
    return np.array([x + w / 2.0, y + h / 2.0]), pad_scale * max(w, h, 1.0)


def dynamic_zoom_in(
    bbox: np.ndarray, rng: np.random.Generator, pad_scale: float = 1.5, scale_jitter: float = 0.25, shift_jitter: float = 0.25
) -> tuple[np.ndarray, float]:
    """GDR-Net's dynamic zoom-in: the box centre shifted by ``U(-shift, shift) * (w, h)`` and its
    size scaled by ``U(1 - scale, 1 + scale)`` before padding to a square."""
    x, y, w, h = (float(v) for v in bbox)
    c = np.array([x + w / 2.0, y + h / 2.0]) + rng.uniform(-shift_jitter, shift_jitter, 2) * np.array([w, h])
    s = rng.uniform(1.0 - scale_jitter, 1.0 + scale_jitter)
    return c, pad_scale * max(w, h, 1.0) * s


def crop_affine(center: np.ndarray, side: float, out: int) -> np.ndarray:
    """``(3, 3)`` the crop's map from image to crop pixels (see the module docstring)."""
    s = out / float(side)
    x1, y1 = center[0] - side / 2.0, center[1] - side / 2.0
    return np.array([[s, 0.0, -s * x1], [0.0, s, -s * y1], [0.0, 0.0, 1.0]])


def crop_image(img: np.ndarray, A: np.ndarray, out: int, nearest: bool = False) -> np.ndarray:
    """Warp ``img (H, W[, C])`` with the crop ``A``; outside the image is 0."""
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(img, A[:2], (out, out), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
