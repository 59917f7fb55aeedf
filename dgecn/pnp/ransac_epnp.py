"""RANSAC-EPnP: OpenCV ``solvePnPRansac`` with EPnP, then Levenberg-Marquardt on the inliers."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..extractors.base import Correspondences
from .base import PnPHead, PoseEstimate

__all__ = ["RansacEPnP", "RansacParams", "checked_pose", "solve_instances", "solve_ransac_epnp"]


@dataclass(frozen=True)
class RansacParams:
    """Parameters of ``solve_ransac_epnp`` (see ``conf/pnp/ransac_epnp.yaml`` for the choice).

    Attributes:
        reprojection_error: RANSAC inlier threshold, pixels.
        iterations: RANSAC iteration cap (OpenCV stops earlier once ``confidence`` is reached).
        confidence: RANSAC confidence in (0, 1).
        refine: LM refinement on the inliers.
        adaptive_k: re-select inliers at ``adaptive_k`` x the estimated inlier noise and refine
            again (0 = off).
        min_threshold: floor of the adaptive threshold, pixels.
        min_inliers: fewer inliers than this is a failure.
    """

    reprojection_error: float = 40.0
    iterations: int = 500
    confidence: float = 0.999
    refine: bool = True
    adaptive_k: float = 3.0
    min_threshold: float = 2.0
    min_inliers: int = 6

    def __post_init__(self) -> None:
        if self.reprojection_error <= 0:
            raise ValueError(f"pnp.reprojection_error must be > 0 pixels, got {self.reprojection_error}")
        if not 0 < self.confidence < 1:
            raise ValueError(f"pnp.confidence must be in (0, 1), got {self.confidence}")
        if self.iterations < 1:
            raise ValueError(f"pnp.iterations must be >= 1, got {self.iterations}")
        if self.min_inliers < 4:
            raise ValueError(f"pnp.min_inliers must be >= 4, got {self.min_inliers}")


def solve_ransac_epnp(
    x3d: np.ndarray, x2d: np.ndarray, K: np.ndarray, params: RansacParams = RansacParams()
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Pose of one instance from its correspondences.

    1. ``cv2.solvePnPRansac`` (EPnP minimal solver) with ``params.reprojection_error`` pixels.
    2. LM refinement (``cv2.solvePnPRefineLM``) on the RANSAC inliers.
    3. With ``adaptive_k > 0``: the inlier noise level is estimated from the median residual of
       those inliers (a 2D Gaussian residual's norm has median ``1.1774 sigma``), the inliers
       are re-selected with ``max(min_threshold, params.adaptive_k * sigma)`` (never above the RANSAC
       threshold) and LM runs again. At low noise this drops outliers that happened to fall
       inside the wide RANSAC threshold; at high noise it keeps the inliers.

    Args:
        x3d: ``(P, 3)`` model points, metres. x2d: ``(P, 2)`` pixels. K: ``(3, 3)``.

    Returns:
        ``R (3, 3)``, ``t (3,)`` metres and whether the solve succeeded (a failure is never an
        exception: too few points, no consensus, or a non-finite/behind-camera pose).
    """
    reprojection_error, min_inliers, min_threshold = params.reprojection_error, params.min_inliers, params.min_threshold
    eye, zero = np.eye(3), np.zeros(3)
    if x3d.shape[0] < max(min_inliers, 5):
        return eye, zero, False
    x3d = np.ascontiguousarray(x3d, dtype=np.float64)
    x2d = np.ascontiguousarray(x2d, dtype=np.float64)
    K = np.ascontiguousarray(K, dtype=np.float64)
    try:
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(
            x3d, x2d, K, None,
            iterationsCount=int(params.iterations),
            reprojectionError=float(reprojection_error),
            confidence=float(params.confidence),
            flags=cv2.SOLVEPNP_EPNP,
        )
    except cv2.error:
        return eye, zero, False
    if not ok or inliers is None or len(inliers) < min_inliers:
        return eye, zero, False
    idx = inliers[:, 0]
    try:
        if params.refine:
            rvec, tvec = cv2.solvePnPRefineLM(x3d[idx], x2d[idx], K, None, rvec, tvec)
            if params.adaptive_k > 0:
                proj, _ = cv2.projectPoints(x3d, rvec, tvec, K, None)
                res = np.linalg.norm(proj[:, 0] - x2d, axis=1)
                sigma = float(np.median(res[idx])) / 1.1774
                thr = min(float(reprojection_error), max(min_threshold, params.adaptive_k * sigma))
                idx2 = np.nonzero(res < thr)[0]
                if len(idx2) >= min_inliers:
                    rvec, tvec = cv2.solvePnPRefineLM(x3d[idx2], x2d[idx2], K, None, rvec, tvec)
    except cv2.error:
        return eye, zero, False
    return checked_pose(rvec, tvec)


def checked_pose(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """OpenCV ``rvec, tvec`` -> ``R (3, 3)``, ``t (3,)``, ok; non-finite or behind-camera poses
    are failures (identity, zero, ``False``)."""
    R, _ = cv2.Rodrigues(rvec)
    t = tvec.reshape(3)
    if not (np.isfinite(R).all() and np.isfinite(t).all()) or t[2] <= 0:
        return np.eye(3), np.zeros(3), False
    return R, t, True


def solve_instances(corr: Correspondences, keep: torch.Tensor, solver: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple]) -> PoseEstimate:
    """Run a NumPy per-instance solver ``solver(x3d (P,3), x2d (P,2), K) -> (R, t, ok)`` on the
    hypotheses of each instance where ``keep (N, G, M)`` is true; returns the batch's poses."""
    N = corr.num_instances
    x2d = corr.x2d.detach().double().cpu().numpy().reshape(N, -1, 2)
    x3d = corr.x3d.detach().double().cpu().numpy().reshape(N, -1, 3)
    keep_np = keep.cpu().numpy().reshape(N, -1)
    K = corr.K.detach().double().cpu().numpy()
    Rs, ts, oks = np.zeros((N, 3, 3)), np.zeros((N, 3)), np.zeros(N, dtype=bool)
    for i in range(N):
        m = keep_np[i]
        Rs[i], ts[i], oks[i] = solver(x3d[i][m], x2d[i][m], K[i])
    dev, dt = corr.x2d.device, corr.x2d.dtype
    return PoseEstimate(
        R=torch.as_tensor(Rs, dtype=dt, device=dev), t=torch.as_tensor(ts, dtype=dt, device=dev), valid=torch.as_tensor(oks, device=dev)
    )


class RansacEPnP(PnPHead):
    """The paper's "RANSAC-based PnP" row: not differentiable, no weights.

    Hypotheses with ``valid=False`` or ``weight <= min_weight`` are left out; ``params`` are the
    fields of ``RansacParams`` (see ``conf/pnp/ransac_epnp.yaml`` for why these values).
    """

    differentiable = False

    def __init__(self, min_weight: float = 0.0, **params) -> None:
        super().__init__()
        self.params = RansacParams(**params)
        self.min_weight = min_weight

    @torch.no_grad()
    def forward(self, corr: Correspondences) -> PoseEstimate:
        keep = corr.valid & (corr.weight > self.min_weight)
        return solve_instances(corr, keep, lambda x3d, x2d, K: solve_ransac_epnp(x3d, x2d, K, self.params))
