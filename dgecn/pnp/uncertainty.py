"""``pnp=pvnet_uncertainty``: PVNet's uncertainty-driven PnP (Peng et al., CVPR 2019, 3.3).

Per keypoint group the hypotheses (PVNet: its voting hypotheses, weighted by their inlier
ratios) give a mean ``mu_g`` and a 2 x 2 covariance ``Sigma_g``; the pose minimises the
Mahalanobis reprojection error ``sum_g (pi(R X_g + t) - mu_g)^T Sigma_g^-1 (pi(R X_g + t) - mu_g)``,
started from EPnP on the means (OpenCV) and solved by Levenberg-Marquardt on the whitened
residuals (SciPy). Not differentiable, no weights; it reads any extractor whose groups are
keypoints (one 3D point per group).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from scipy.optimize import least_squares

from ..extractors.base import Correspondences
from .base import PnPHead, PoseEstimate
from .oracle import solve_pnp_inliers
from .ransac_epnp import checked_pose

__all__ = ["UncertaintyPnP", "keypoint_distributions", "uncertainty_pnp"]


def keypoint_distributions(corr: Correspondences, min_weight: float = 0.0, ridge: float = 1.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The weighted mean and covariance of each group's hypotheses.

    Args:
        corr: ``Correspondences`` with one 3D point per group (keypoints).
        min_weight: hypotheses with ``weight <= min_weight`` are left out.
        ridge: added to the covariance's diagonal (pixels^2), so a tight cluster is not a
            singular one.

    Returns:
        ``mean (N, G, 2)`` pixels, ``cov (N, G, 2, 2)`` pixels^2, ``ok (N, G)``: groups with at
        least two weighted hypotheses.
    """
    w = (corr.weight * (corr.valid & (corr.weight > min_weight))).double()
    W = w.sum(-1)
    x = corr.x2d.double()
    mean = (w[..., None] * x).sum(2) / W.clamp_min(1e-12)[..., None]
    d = x - mean[:, :, None]
    cov = torch.einsum("ngm,ngmi,ngmj->ngij", w, d, d) / W.clamp_min(1e-12)[..., None, None]
    cov = cov + ridge * torch.eye(2, dtype=cov.dtype, device=cov.device)
    ok = ((w > 0).sum(-1) >= 2) & (W > 0)
    return mean, cov, ok


def uncertainty_pnp(x3d: np.ndarray, mean: np.ndarray, cov: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """One instance: ``x3d (G, 3)`` metres, ``mean (G, 2)``, ``cov (G, 2, 2)`` pixels; ``K (3, 3)``.
    Returns ``R (3, 3)``, ``t (3,)`` metres and ok (at least 4 groups, a finite pose in front
    of the camera)."""
    R0, t0, ok = solve_pnp_inliers(x3d, mean, K)  # EPnP + LM on the means (at least 4)
    if not ok:
        return R0, t0, False
    x3d, mean, K = (np.ascontiguousarray(a, dtype=np.float64) for a in (x3d, mean, K))
    rvec, tvec = cv2.Rodrigues(R0)[0], t0.reshape(3, 1)
    # whitening: L_g^T L_g = Sigma_g^-1, residual' = L_g r_g
    white = np.linalg.cholesky(np.linalg.inv(cov)).transpose(0, 2, 1)  # (G, 2, 2) upper: L_g

    def residuals(y: np.ndarray) -> np.ndarray:
        proj, _ = cv2.projectPoints(x3d, y[:3], y[3:], K, None)
        r = proj.reshape(-1, 2) - mean
        return np.einsum("gij,gj->gi", white, r).ravel()

    y0 = np.concatenate((rvec.ravel(), tvec.ravel()))
    sol = least_squares(residuals, y0, method="lm", xtol=1e-12, ftol=1e-12, max_nfev=200)
    y = sol.x if np.isfinite(sol.x).all() else y0
    return checked_pose(y[:3].reshape(3, 1), y[3:].reshape(3, 1))


class UncertaintyPnP(PnPHead):
    """PVNet's uncertainty-driven PnP on each group's hypothesis distribution.

    Args:
        min_weight: hypotheses with ``weight <= min_weight`` are left out.
        ridge: pixels^2 added to each covariance's diagonal.
    """

    differentiable = False
    needs_keypoint_groups = True

    def __init__(self, min_weight: float = 0.0, ridge: float = 1.0) -> None:
        super().__init__()
        if ridge <= 0:
            raise ValueError(f"pnp.ridge must be > 0 (pixels^2), got {ridge}")
        self.min_weight, self.ridge = float(min_weight), float(ridge)

    @torch.no_grad()
    def forward(self, corr: Correspondences) -> PoseEstimate:
        spread = (corr.x3d - corr.x3d[:, :, :1]).abs().amax() if corr.x3d.numel() else 0.0
        if spread > 1e-9:
            raise ValueError("pnp=pvnet_uncertainty needs keypoint groups (one 3D point per group, as extractor=pvnet|dgecn|simulated "
                             "give); these correspondences have dense 3D points within a group")
        mean, cov, ok = keypoint_distributions(corr, self.min_weight, self.ridge)
        N = corr.num_instances
        x3d = corr.x3d[:, :, 0].detach().double().cpu().numpy()
        m, c, o, K = mean.cpu().numpy(), cov.cpu().numpy(), ok.cpu().numpy(), corr.K.detach().double().cpu().numpy()
        Rs, ts, oks = np.zeros((N, 3, 3)), np.zeros((N, 3)), np.zeros(N, dtype=bool)
        for i in range(N):
            Rs[i], ts[i], oks[i] = uncertainty_pnp(x3d[i][o[i]], m[i][o[i]], c[i][o[i]], K[i])
        dev, dt = corr.x2d.device, corr.x2d.dtype
        return PoseEstimate(R=torch.as_tensor(Rs, dtype=dt, device=dev), t=torch.as_tensor(ts, dtype=dt, device=dev), valid=torch.as_tensor(oks, device=dev))
