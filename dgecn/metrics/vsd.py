"""VSD, the BOP 2019 Visible Surface Discrepancy (Hodan et al. 2016/2018; BOP toolkit
``pose_error.vsd`` and ``visibility.py`` with ``visib_mode='bop19'``; written from their
definitions).

With the distance images (distance of the surface point from the camera centre, not its depth)
of the test image ``D_I``, of the object rendered at the GT pose ``D_gt`` and at the estimate
``D_est`` (0 = no surface):

* visible GT surface ``V_gt = D_gt > 0 and (D_gt - D_I <= delta or D_I = 0)``;
* visible estimate ``V_est = (D_est > 0 and (D_est - D_I <= delta or D_I = 0)) or (V_gt and D_est > 0)``;
* ``e_VSD(tau) = (#{V_gt & V_est : |D_gt - D_est| >= tau} + #(V_gt xor V_est)) / #(V_gt | V_est)``,
  with ``tau`` a fraction of the object diameter (BOP19: ``0.05 ... 0.5``), and 1 when the
  union is empty.

BOP19 counts an estimate correct at ``(tau, theta)`` when ``e_VSD(tau) < theta`` for
``theta = 0.05 ... 0.5``; AR_VSD is the mean recall over the 10 x 10 pairs. The depth images
are rendered by the caller (the evaluator, which owns the renderer and the files).
"""

from __future__ import annotations

import numpy as np

__all__ = ["VSD_TAUS", "VSD_THETAS", "depth_to_distance", "vsd", "vsd_visibility"]

VSD_TAUS = tuple(np.arange(0.05, 0.51, 0.05).round(2).tolist())  # misalignment tolerance, x diameter
VSD_THETAS = tuple(np.arange(0.05, 0.51, 0.05).round(2).tolist())  # correctness thresholds on e_VSD


def depth_to_distance(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``(H, W)`` depth (camera-frame z, metres; 0 = none) -> distance from the camera centre
    along each pixel's ray (metres; 0 stays 0). Pixel ``(u, v)`` looks along ``K^-1 (u, v, 1)``."""
    H, W = depth.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return depth * np.sqrt(x * x + y * y + 1.0)


def vsd_visibility(dist_test: np.ndarray, dist_model: np.ndarray, delta: float) -> np.ndarray:
    """``(H, W)`` bool: where the rendered surface ``dist_model`` is visible in the test image
    (not behind the measured surface by more than ``delta`` metres, or no measurement)."""
    return (dist_model > 0) & ((dist_model - dist_test <= delta) | (dist_test == 0))


def vsd(
    depth_est: np.ndarray,
    depth_gt: np.ndarray,
    depth_test: np.ndarray,
    K: np.ndarray,
    diameter: float,
    delta: float = 0.015,
    taus: tuple[float, ...] = VSD_TAUS,
) -> np.ndarray:
    """``e_VSD`` at every ``tau``.

    Args:
        depth_est, depth_gt: ``(H, W)`` the object rendered alone at the estimate / GT pose
            (metres, 0 = background); depth_test: ``(H, W)`` the test image's depth (metres,
            0 = missing); K: ``(3, 3)``; diameter: metres; delta: the visibility tolerance
            (metres; BOP19: 15 mm); taus: fractions of the diameter.

    Returns:
        ``(len(taus),)`` errors in [0, 1].
    """
    d_test, d_gt, d_est = (depth_to_distance(np.asarray(d, dtype=np.float64), np.asarray(K, dtype=np.float64)) for d in (depth_test, depth_gt, depth_est))
    vis_gt = vsd_visibility(d_test, d_gt, delta)
    vis_est = vsd_visibility(d_test, d_est, delta) | (vis_gt & (d_est > 0))
    inter, union = vis_gt & vis_est, vis_gt | vis_est
    n_union = int(union.sum())
    if n_union == 0:
        return np.ones(len(taus))
    n_xor = n_union - int(inter.sum())
    diff = np.abs(d_gt[inter] - d_est[inter]) / diameter
    return np.array([(int((diff >= tau).sum()) + n_xor) / n_union for tau in taus])
