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
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    if not (np.isfinite(R).all() and np.isfinite(t).all()) or t[2] <= 0:
        return eye, zero, False
    return R, t, True


class OraclePnP(PnPHead):
    """PnP on the ground-truth inliers (needs ``Correspondences.inlier``)."""

    differentiable = False

    @torch.no_grad()
    def forward(self, corr: Correspondences) -> PoseEstimate:
        if corr.inlier is None:
            raise ValueError(
                "pnp=oracle needs the ground-truth inlier mask Correspondences.inlier, which only synthetic "
                "benchmarks provide (data=sphere); this datamodule does not give it"
            )
        N = corr.num_instances
        keep = (corr.inlier & corr.valid).cpu().numpy().reshape(N, -1)
        x2d = corr.x2d.detach().double().cpu().numpy().reshape(N, -1, 2)
        x3d = corr.x3d.detach().double().cpu().numpy().reshape(N, -1, 3)
        K = corr.K.detach().double().cpu().numpy()
        Rs, ts, oks = np.zeros((N, 3, 3)), np.zeros((N, 3)), np.zeros(N, dtype=bool)
        for i in range(N):
            Rs[i], ts[i], oks[i] = solve_pnp_inliers(x3d[i][keep[i]], x2d[i][keep[i]], K[i])
        dev, dt = corr.x2d.device, corr.x2d.dtype
        return PoseEstimate(R=torch.as_tensor(Rs, dtype=dt, device=dev), t=torch.as_tensor(ts, dtype=dt, device=dev), valid=torch.as_tensor(oks, device=dev))
