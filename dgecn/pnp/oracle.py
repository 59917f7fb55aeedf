"""Oracle PnP (benchmark reference, not a paper head): OpenCV PnP on the true inliers only.

Told which hypotheses are outliers (``Correspondences.inlier``, which only synthetic benchmarks
know), it solves EPnP on the inliers and refines with Levenberg-Marquardt. Under Gaussian
noise this is the maximum-likelihood pose, the practical accuracy limit every other head is
compared with.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from ..extractors.base import Correspondences
from .base import PnPHead, PoseEstimate
from .ransac_epnp import checked_pose, solve_instances

__all__ = ["OraclePnP", "solve_pnp_inliers"]


def solve_pnp_inliers(x3d: np.ndarray, x2d: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """EPnP then LM on all given (inlier) correspondences of one instance.

    ``x3d (P, 3)`` metres, ``x2d (P, 2)`` pixels, ``K (3, 3)``. Returns ``R, t, ok``."""
    eye, zero = np.eye(3), np.zeros(3)
    if x3d.shape[0] < 4:
        return eye, zero, False
    x3d = np.ascontiguousarray(x3d, dtype=np.float64)
    x2d = np.ascontiguousarray(x2d, dtype=np.float64)
    K = np.ascontiguousarray(K, dtype=np.float64)
    try:
        ok, rvec, tvec = cv2.solvePnP(x3d, x2d, K, None, flags=cv2.SOLVEPNP_EPNP)
        if not ok:
            return eye, zero, False
        rvec, tvec = cv2.solvePnPRefineLM(x3d, x2d, K, None, rvec, tvec)
    except cv2.error:
        return eye, zero, False
    return checked_pose(rvec, tvec)


class OraclePnP(PnPHead):
    """PnP on the ground-truth inliers (needs ``Correspondences.inlier``)."""

    differentiable = False

    @torch.no_grad()
    def forward(self, corr: Correspondences) -> PoseEstimate:
        if corr.inlier is None:
            raise ValueError(
                "pnp=oracle needs the ground-truth inlier mask Correspondences.inlier, which only simulated "
                "hypotheses have (data=sphere, or the BOP datamodules' data.hypotheses); this batch has none"
            )
        return solve_instances(corr, corr.inlier & corr.valid, solve_pnp_inliers)
