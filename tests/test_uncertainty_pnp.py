"""pnp=pvnet_uncertainty: keypoint means and covariances, Mahalanobis PnP."""

import math

import numpy as np
import pytest
import torch

from dgecn.extractors import Correspondences
from dgecn.geometry import project, transform
from dgecn.pnp import UncertaintyPnP, keypoint_distributions

K = torch.tensor([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], dtype=torch.float64)


def _rot(a: float) -> torch.Tensor:
    return torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]], dtype=torch.float64)


def _corr(x2d, x3d, weight):
    N, G, M, _ = x2d.shape
    return Correspondences(x2d=x2d, x3d=x3d, weight=weight, valid=torch.ones(N, G, M, dtype=torch.bool), K=K.expand(N, 3, 3),
                           roi_center=torch.zeros(N, 2, dtype=torch.float64), roi_scale=torch.ones(N, dtype=torch.float64), obj_id=torch.ones(N, dtype=torch.long))


def _scene(seed=0, M=40):
    g = torch.Generator().manual_seed(seed)
    kps = (torch.rand(9, 3, generator=g, dtype=torch.float64) - 0.5) * 0.15
    R, t = _rot(0.4), torch.tensor([0.02, -0.01, 0.6], dtype=torch.float64)
    uv = project(transform(kps[None], R[None], t[None]), K[None])[0]  # (9, 2)
    return g, kps, R, t, uv


def test_means_and_covariances_of_the_weighted_hypotheses():
    x2d = torch.tensor([[[[0.0, 0.0], [2.0, 0.0], [100.0, 100.0]]]], dtype=torch.float64)
    w = torch.tensor([[[1.0, 1.0, 0.0]]], dtype=torch.float64)  # the third has no weight
    corr = Correspondences(x2d=x2d, x3d=torch.zeros(1, 1, 3, 3, dtype=torch.float64), weight=w, valid=torch.ones(1, 1, 3, dtype=torch.bool),
                           K=K[None], roi_center=torch.zeros(1, 2), roi_scale=torch.ones(1), obj_id=torch.ones(1, dtype=torch.long))
    mean, cov, ok = keypoint_distributions(corr, ridge=0.5)
    assert torch.allclose(mean[0, 0], torch.tensor([1.0, 0.0], dtype=torch.float64))
    assert torch.allclose(cov[0, 0], torch.tensor([[1.5, 0.0], [0.0, 0.5]], dtype=torch.float64)) and ok.all()


def test_exact_hypotheses_give_the_pose_and_the_covariance_discounts_a_biased_keypoint():
    g, kps, R, t, uv = _scene()
    M = 40
    # every keypoint: tight hypotheses (0.5 px) ... except keypoint 0, spread 40 px along u and biased by +25 px along u
    noise = torch.randn(9, M, 2, generator=g, dtype=torch.float64) * 0.5
    noise[0, :, 0] = noise[0, :, 0] * 80 + 25.0
    x2d = (uv[:, None] + noise)[None]
    x3d = kps[None, :, None].expand(1, 9, M, 3)
    corr = _corr(x2d, x3d, torch.ones(1, 9, M, dtype=torch.float64))
    est = UncertaintyPnP(ridge=0.1)(corr)
    assert est.valid.all()
    err_unc = (est.t[0] - t).norm().item()
    # the same solver with the covariances ignored (plain EPnP + LM on the means)
    import cv2

    mean = keypoint_distributions(corr)[0][0].numpy()
    _, rv, tv = cv2.solvePnP(kps.numpy(), mean, K.numpy(), None, flags=cv2.SOLVEPNP_EPNP)
    rv, tv = cv2.solvePnPRefineLM(kps.numpy(), mean, K.numpy(), None, rv, tv)
    err_plain = float(np.linalg.norm(tv.ravel() - t.numpy()))
    assert err_unc < 0.2 * err_plain and err_unc < 2e-3
    # exact hypotheses: the pose to numerical precision
    exact = _corr(uv[None, :, None].expand(1, 9, 3, 2).contiguous(), kps[None, :, None].expand(1, 9, 3, 3), torch.ones(1, 9, 3, dtype=torch.float64))
    est = UncertaintyPnP()(exact)
    assert torch.allclose(est.t[0], t, atol=1e-8) and torch.allclose(est.R[0], R, atol=1e-8)


def test_dense_groups_are_refused():
    _, kps, _, _, uv = _scene()
    x3d = kps[None, :, None].expand(1, 9, 3, 3).clone()
    x3d[0, 0, 1] += 0.01  # two 3D points in one group
    corr = _corr(uv[None, :, None].expand(1, 9, 3, 2).contiguous(), x3d, torch.ones(1, 9, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="needs keypoint groups"):
        UncertaintyPnP()(corr)
    with pytest.raises(ValueError, match="ridge must be > 0"):
        UncertaintyPnP(ridge=0.0)
