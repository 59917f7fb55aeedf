import pytest
import torch

from datamodules.sphere import SphereDataset, collate_correspondence_samples, cube_keypoints
from dgecn.extractors import Correspondences
from dgecn.losses import point_matching_loss
from dgecn.metrics import add
from dgecn.pnp import PointNetPnP, RansacEPnP
from dgecn.pnp.base import PnPHead

from .conftest import fit_fixed_batch

KP = torch.as_tensor(cube_keypoints())


def batch(n=16, sigma=0.0, ratio=0.1, seed=0):
    return collate_correspondence_samples([SphereDataset(n, sigma, ratio, seed=seed)[i] for i in range(n)])


def test_ransac_epnp_exact_at_zero_noise_with_outliers():
    b = batch(16, 0.0, 0.3)
    est = RansacEPnP()(b["corr"])
    assert est.valid.all()
    e = add(est.R.double(), est.t.double(), b["R_gt"].double(), b["t_gt"].double(), KP)
    assert e.max() < 1e-3


def test_ransac_epnp_reports_failures_as_invalid():
    b = batch(2, 0.0, 0.1)
    corr = b["corr"]
    corr.valid[1] = False  # no usable hypotheses
    corr.valid[1, 0, :3] = True
    est = RansacEPnP()(corr)
    assert est.valid.tolist() == [True, False]
    junk = Correspondences(**{**corr.__dict__, "x2d": torch.full_like(corr.x2d, float("nan"))})
    assert not RansacEPnP()(junk).valid.any()


def test_ransac_epnp_ignores_invalid_hypotheses():
    b = batch(4, 0.0, 0.0)
    corr = b["corr"]
    corr.x2d[:, :, 100:] = 5000.0  # garbage, but flagged invalid
    corr.valid[:, :, 100:] = False
    est = RansacEPnP(adaptive_k=0.0, reprojection_error=1.0)(corr)
    e = add(est.R.double(), est.t.double(), b["R_gt"].double(), b["t_gt"].double(), KP)
    assert est.valid.all() and e.max() < 1e-3


def test_ransac_epnp_config_validation():
    with pytest.raises(ValueError, match="pnp.reprojection_error"):
        RansacEPnP(reprojection_error=0)
    with pytest.raises(ValueError, match="pnp.confidence"):
        RansacEPnP(confidence=1.0)


def test_pointnet_shapes_valid_rotation_and_order_invariance():
    torch.manual_seed(0)
    head = PointNetPnP()
    # larger output weights than the initialisation's, so the test sees the whole network
    torch.nn.init.normal_(head.out.weight, std=0.1)
    b = batch(3, 5.0, 0.2)
    corr = b["corr"]
    est = head(corr)
    assert est.R.shape == (3, 3, 3) and est.t.shape == (3, 3) and est.valid.all()
    assert torch.allclose(est.R.transpose(-1, -2) @ est.R, torch.eye(3).expand(3, 3, 3), atol=1e-5)
    perm = torch.randperm(corr.num_hypotheses)
    shuffled = Correspondences(**{**corr.__dict__, "x2d": corr.x2d[:, :, perm], "x3d": corr.x3d[:, :, perm],
                                  "weight": corr.weight[:, :, perm], "valid": corr.valid[:, :, perm], "feat": corr.feat[:, :, perm]})
    est2 = head(shuffled)
    assert torch.allclose(est.R, est2.R, atol=1e-5) and torch.allclose(est.t, est2.t, atol=1e-5)
    # padding with invalid hypotheses changes nothing
    pad = lambda x, v: torch.cat((x, torch.full_like(x[:, :, :10], v)), dim=2)  # noqa: E731
    padded = Correspondences(**{**corr.__dict__, "x2d": pad(corr.x2d, 1e4), "x3d": pad(corr.x3d, 9.0), "weight": pad(corr.weight, 1.0),
                                "valid": pad(corr.valid, False), "feat": pad(corr.feat, 0.0),
                                "inlier": pad(corr.inlier, False)})
    est3 = head(padded)
    assert torch.allclose(est.t, est3.t, atol=1e-5)
    # a keypoint group with no valid hypothesis still gives a finite pose
    empty = Correspondences(**{**corr.__dict__, "valid": corr.valid.clone()})
    empty.valid[:, 3] = False
    est4 = head(empty)
    assert torch.isfinite(est4.R).all() and torch.isfinite(est4.t).all()
    with pytest.raises(ValueError, match="num_groups"):
        PointNetPnP(num_groups=4)(corr)


def test_pointnet_learns_a_fixed_batch():
    torch.manual_seed(0)
    first, last = fit_fixed_batch(PointNetPnP(hidden=64, fc=(128, 64)), batch(8, 2.0, 0.1, seed=3), steps=150, lr=2e-3)
    assert last < 0.3 * first


def test_point_matching_loss_values_and_symmetry():
    pts = torch.tensor([[[1.0, 0, 0], [-1.0, 0, 0]]])
    eye = torch.eye(3)[None]
    t0 = torch.zeros(1, 3)
    assert point_matching_loss(eye, t0 + torch.tensor([0.0, 0, 0.5]), eye, t0, pts).item() == pytest.approx(0.5)
    flip = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))[None]
    assert point_matching_loss(flip, t0, eye, t0, pts).item() == pytest.approx(2.0)
    sym_R = torch.stack((torch.eye(3), flip[0]))[None]
    assert point_matching_loss(flip, t0, eye, t0, pts, sym_R, torch.zeros(1, 2, 3)).item() == pytest.approx(0.0, abs=1e-7)


def test_symmetric_point_matching_loss_picks_the_equivalent_at_the_smallest_rms_distance():
    """The closed-form pick (moments, O(S)) is the equivalent a brute-force RMS search over every
    point picks; the loss is the mean distance to it, with its gradient, and never below the
    min over the equivalents (a discretised continuous symmetry has hundreds)."""
    from dgecn.geometry import transform

    g = torch.Generator().manual_seed(0)
    N, S, P = 6, 40, 30
    sym_R = torch.linalg.qr(torch.randn(N, S, 3, 3, generator=g))[0]
    sym_R[:, 0] = torch.eye(3)
    sym_t = 0.01 * torch.randn(N, S, 3, generator=g)
    pts, R_gt, t_gt = 0.05 * torch.randn(N, P, 3, generator=g), torch.linalg.qr(torch.randn(N, 3, 3, generator=g))[0], torch.randn(N, 3, generator=g)
    R_s, t_s = R_gt[:, None] @ sym_R, (R_gt[:, None] @ sym_t[..., None])[..., 0] + t_gt[:, None]
    out = []
    for reference in (False, True):
        R = torch.linalg.qr(torch.randn(N, 3, 3, generator=torch.Generator().manual_seed(1)))[0].requires_grad_()
        t = (t_gt + 0.02 * torch.randn(N, 3, generator=torch.Generator().manual_seed(2))).requires_grad_()
        if reference:
            dist = (transform(pts, R, t)[:, None] - transform(pts[:, None], R_s, t_s)).norm(dim=-1)  # (N, S, P)
            best = dist.detach().square().mean(-1).argmin(1)
            value = dist[torch.arange(N), best].mean(-1)
            assert (value.detach() >= dist.detach().mean(-1).min(1).values - 1e-7).all()
        else:
            value = point_matching_loss(R, t, R_gt, t_gt, pts, sym_R, sym_t)
        value.sum().backward()
        out.append((value.detach(), R.grad, t.grad))
    for a, b in zip(*out):
        assert torch.allclose(a, b, atol=1e-6)


def test_heads_share_the_interface():
    for head in (RansacEPnP(), PointNetPnP()):
        assert isinstance(head, PnPHead)
    assert RansacEPnP.differentiable is False and PointNetPnP.differentiable is True
    assert not RansacEPnP().has_weights and PointNetPnP().has_weights
