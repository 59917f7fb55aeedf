"""Camera-roll augmentation: a training view as the same camera rolled about its optical axis sees it.

A rotation of the camera about its own centre moves every pixel by the homography
``H = K Rz K^-1``; for a roll (a rotation ``Rz`` about the optical axis z) its last row is
``(0, 0, 1)``, so it is the affine map ``A = H[:2]``, exact for any ``K`` (with ``fx != fy`` it is
not a rigid turn of the pixels, and still exact). A roll keeps each point's z, so the depth map
moves with the same map and keeps its values. The rolled view's poses are ``(Rz R, Rz t)``, a
neighbour view's motion ``T`` (target camera -> neighbour camera) becomes ``Rz T Rz^T`` when the
neighbour is rolled alike, and nothing else changes: the rolled image is the one a rolled camera
would have rendered, but for the corners the original view did not see (0, and marked invalid).

PVNet (Peng et al. 2019) trains with 2D rotations of its images (-30 to 30 degrees) for the same
reason: more orientations of each object per training view. Pure functions; units: radians,
pixels, metres.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["roll_matrices", "roll_pose", "roll_motion", "warp_rolled", "mask_bbox", "rolled_bbox"]


def roll_matrices(K: np.ndarray, angle: float) -> tuple[np.ndarray, np.ndarray]:
    """The roll by ``angle`` radians about the camera's z axis.

    Args:
        K: ``(3, 3)`` intrinsics (pixels); angle: radians (positive turns camera x towards y).

    Returns:
        ``Rz (3, 3)``, the camera-frame rotation (a point ``X`` of the old camera frame is ``Rz X``
        in the rolled one), and ``A (2, 3)``, the pixel map of the old image onto the rolled
        one (``cv2.warpAffine``'s forward map).
    """
    c, s = float(np.cos(angle)), float(np.sin(angle))
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    H = K @ Rz @ np.linalg.inv(K)
    return Rz, (H / H[2, 2])[:2]


def roll_pose(R: np.ndarray, t: np.ndarray, Rz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Model-to-camera pose ``R (3, 3)``, ``t (3,)`` metres in the rolled camera: ``(Rz R, Rz t)``."""
    return Rz @ R, Rz @ t


def roll_motion(T: np.ndarray, Rz: np.ndarray) -> np.ndarray:
    """``(4, 4)`` target-camera -> neighbour-camera motion when both cameras are rolled by ``Rz``:
    ``Rz T Rz^T``."""
    Q = np.eye(4)
    Q[:3, :3] = Rz
    return Q @ T @ Q.T


def warp_rolled(img: np.ndarray, A: np.ndarray, nearest: bool = False) -> np.ndarray:
    """``img (H, W[, C])`` moved by the roll's pixel map ``A (2, 3)``, the same size; 0 where the
    original view did not see. ``nearest`` for depth maps and masks (no blend across edges)."""
    H, W = img.shape[:2]
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(img, A, (W, H), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def mask_bbox(mask: np.ndarray) -> np.ndarray | None:
    """``(x, y, w, h)`` pixels of a bool ``mask (H, W)`` (BOP's ``bbox_visib`` of a visible mask);
    ``None`` when it is empty."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    return np.array([xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1], dtype=np.float64)


def rolled_bbox(bbox: np.ndarray, A: np.ndarray, size: tuple[int, int]) -> np.ndarray | None:
    """The box ``(x, y, w, h)`` around the rolled corners of ``bbox``, clipped to the image
    ``size = (W, H)``; ``None`` when nothing of it is left inside. For splits without masks."""
    x, y, w, h = (float(v) for v in bbox)
    corners = np.array([[x, y, 1.0], [x + w, y, 1.0], [x, y + h, 1.0], [x + w, y + h, 1.0]]) @ A.T
    lo = np.maximum(corners.min(0), 0.0)
    hi = np.minimum(corners.max(0), [size[0], size[1]])
    if (hi <= lo).any():
        return None
    return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])
