"""DG-PnP, Patch-PnP, BPnP and the oracle: contracts, invariances, gradients."""

import dataclasses

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from datamodules.sphere import SphereDataset, collate_correspondence_samples, cube_keypoints
from dgecn.extractors import Correspondences
from dgecn.geometry import axis_angle_to_matrix, project, transform
from dgecn.losses import point_matching_loss
from dgecn.metrics import add
from dgecn.pnp import BPnP, DGPnP, OraclePnP, PatchPnP, PnPHead, PoseEstimate, bpnp_solve, splat_hypotheses
from dgecn.pnp.bpnp import _objective, levenberg_marquardt, reprojection_residuals
from dgecn.pnp.dgpnp import knn_graph

from .conftest import ROOT, fit_fixed_batch

KP = torch.as_tensor(cube_keypoints()).float()
SMALL_DG = dict(k=6, edge_dims=(16, 16), emb_dim=32, keypoint_dim=16, fc=(32, 16))


def batch(n=4, sigma=2.0, ratio=0.2, seed=0, M=40):
    ds = SphereDataset(n, sigma, ratio, num_hypotheses=M, seed=seed)
    return collate_correspondence_samples([ds[i] for i in range(n)])


def replace(corr: Correspondences, **kw) -> Correspondences:
    return dataclasses.replace(corr, **kw)


def permute_hypotheses(corr: Correspondences, perm: torch.Tensor) -> Correspondences:
    take = lambda x: None if x is None else x[:, :, perm]  # noqa: E731
    return replace(corr, x2d=take(corr.x2d), x3d=take(corr.x3d), weight=take(corr.weight), valid=take(corr.valid),
                   feat=take(corr.feat), inlier=take(corr.inlier))


def permute_groups(corr: Correspondences, perm: torch.Tensor) -> Correspondences:
    take = lambda x: None if x is None else x[:, perm]  # noqa: E731
    return replace(corr, x2d=take(corr.x2d), x3d=take(corr.x3d), weight=take(corr.weight), valid=take(corr.valid),
                   feat=take(corr.feat), inlier=take(corr.inlier))


def pad(corr: Correspondences, extra: int) -> Correspondences:
    """Append ``extra`` invalid hypotheses per group holding garbage values."""
    N, G = corr.num_instances, corr.num_groups
    g = torch.Generator().manual_seed(1)
    cat = lambda x, junk: torch.cat((x, junk), 2)  # noqa: E731
    return replace(
        corr,
        x2d=cat(corr.x2d, torch.rand(N, G, extra, 2, generator=g) * 1000),
        x3d=cat(corr.x3d, torch.randn(N, G, extra, 3, generator=g)),
        weight=cat(corr.weight, torch.rand(N, G, extra, generator=g)),
        valid=cat(corr.valid, torch.zeros(N, G, extra, dtype=torch.bool)),
        feat=cat(corr.feat, torch.randn(N, G, extra, 6, generator=g) * 5),
        inlier=cat(corr.inlier, torch.zeros(N, G, extra, dtype=torch.bool)),
    )


# ------------------------------------------------------------------ DG-PnP
def test_knn_graph_skips_invalid_points_and_flags_short_sets():
    x = torch.tensor([[[0.0, 0], [1, 0], [10, 0], [2, 0]]])
    valid = torch.tensor([[True, True, False, True]])
    idx, ok = knn_graph(x, valid, k=3)
    assert idx[0, 0].tolist() == [0, 1, 3]  # the invalid point 2 is never a neighbour
    assert ok[0, 0].all() and not ok[0, 2].any()  # an invalid point has no valid edges
    idx, ok = knn_graph(x, valid, k=4)  # only 3 valid points: the 4th slot is flagged
    assert ok[0, 0].sum() == 3


def test_dgpnp_shapes_and_proper_rotations():
    torch.manual_seed(0)
    b = batch()
    est = DGPnP(**SMALL_DG)(b["corr"])
    assert isinstance(est, PoseEstimate)
    assert est.R.shape == (4, 3, 3) and est.t.shape == (4, 3) and est.valid.all()
    eye = torch.eye(3).expand(4, 3, 3)
    assert torch.allclose(est.R @ est.R.transpose(1, 2), eye, atol=1e-5)
    assert torch.allclose(torch.det(est.R), torch.ones(4), atol=1e-5)


def test_dgpnp_is_invariant_to_the_order_of_hypotheses_and_keypoints():
    torch.manual_seed(0)
    head = DGPnP(**SMALL_DG).eval()
    b = batch()
    ref = head(b["corr"])
    perm = torch.randperm(b["corr"].num_hypotheses)
    est = head(permute_hypotheses(b["corr"], perm))
    assert torch.allclose(est.R, ref.R, atol=1e-4) and torch.allclose(est.t, ref.t, atol=1e-4)
    gperm = torch.randperm(b["corr"].num_groups)
    est = head(permute_groups(b["corr"], gperm))
    assert torch.allclose(est.R, ref.R, atol=1e-4) and torch.allclose(est.t, ref.t, atol=1e-4)
    # ... but not to what the hypotheses say
    moved = replace(b["corr"], x2d=b["corr"].x2d + torch.tensor([15.0, -10.0]))
    assert (head(moved).t - ref.t).abs().max() > 1e-4


def test_dgpnp_ignores_padded_hypotheses():
    torch.manual_seed(0)
    head = DGPnP(**SMALL_DG).eval()
    b = batch()
    ref = head(b["corr"])
    est = head(pad(b["corr"], 7))
    assert torch.allclose(est.R, ref.R, atol=1e-5) and torch.allclose(est.t, ref.t, atol=1e-5)


def test_dgpnp_batches_without_coupling_instances():
    torch.manual_seed(0)
    head = DGPnP(**SMALL_DG).eval()
    b = batch(n=5)
    full = head(b["corr"])
    take = lambda x: x[2:3] if isinstance(x, torch.Tensor) else x  # noqa: E731
    one = head(Correspondences(**{f.name: take(getattr(b["corr"], f.name)) for f in dataclasses.fields(Correspondences)}))
    assert torch.allclose(one.R[0], full.R[2], atol=1e-5) and torch.allclose(one.t[0], full.t[2], atol=1e-5)


def test_dgpnp_depth_ablation_and_missing_features():
    torch.manual_seed(0)
    b = batch()
    with_depth = DGPnP(**SMALL_DG)
    no_depth = DGPnP(**SMALL_DG, use_depth=False)
    frame = with_depth.frame(b["corr"])
    assert with_depth.point_features(b["corr"], frame).shape[-1] == 11  # + density inside forward
    assert no_depth.point_features(b["corr"], frame).shape[-1] == 9
    # without depth the head must not read the 3D points at all
    torch.manual_seed(1)
    head = DGPnP(**SMALL_DG, use_depth=False).eval()
    zeroed = replace(b["corr"], feat=torch.cat((torch.zeros_like(b["corr"].feat[..., :3]), b["corr"].feat[..., 3:]), -1))
    assert torch.allclose(head(zeroed).t, head(b["corr"]).t)
    no_feat = replace(b["corr"], feat=None)
    with pytest.raises(ValueError, match="use_depth=false"):
        with_depth(no_feat)
    DGPnP(**SMALL_DG, use_depth=False, use_rgb=False)(no_feat)  # 2D positions + confidence only
    with pytest.raises(ValueError, match="pnp.aggr"):
        DGPnP(aggr="mean")


@pytest.mark.parametrize("aggr", ["weighted", "max"])
def test_dgpnp_learns_a_fixed_batch(aggr):
    torch.manual_seed(0)
    first, last = fit_fixed_batch(DGPnP(**SMALL_DG, aggr=aggr), batch(n=8, sigma=2.0, ratio=0.1, seed=3), steps=120, lr=3e-3)
    assert last < 0.3 * first


# ------------------------------------------------------------------ Patch-PnP
def test_splat_hypotheses_conserves_mass_and_keeps_subcell_positions():
    b = batch(n=2, sigma=0.0, ratio=0.0)
    corr = b["corr"]
    maps, mask = splat_hypotheses(corr, size=16, extent=3.0)  # a wide grid: every keypoint inside
    G = corr.num_groups
    assert maps.shape == (2, 2 * G + 3, 16, 16) and mask.shape == (2, 16, 16)
    mass = maps[:, 0 : 2 * G : 2]
    assert torch.allclose(mass.sum((-1, -2)), torch.full((2, G), 16.0), atol=1e-4)
    # the mass-weighted centroid of a noise-free cluster is the keypoint (bilinear splatting)
    lin = (torch.arange(16) + 0.5) / 16 - 0.5
    cx = (mass * lin * 3.0).sum((-1, -2)) / 16.0
    cy = (mass * lin[:, None] * 3.0).sum((-1, -2)) / 16.0
    kp = (b["kp2d_gt"] - corr.roi_center[:, None]) / corr.roi_scale[:, None, None]
    assert torch.allclose(torch.stack((cx, cy), -1), kp, atol=1e-4)
    assert mask.any() and torch.equal(mask.float(), maps[:, -1])


def test_splat_is_differentiable_in_positions_and_weights():
    b = batch(n=1, sigma=3.0, ratio=0.0)
    x2d = b["corr"].x2d.clone().requires_grad_(True)
    w = b["corr"].weight.clone().requires_grad_(True)
    maps, _ = splat_hypotheses(replace(b["corr"], x2d=x2d, weight=w), size=16, extent=3.0)
    (maps[:, :16] * torch.randn_like(maps[:, :16])).sum().backward()
    assert x2d.grad.abs().sum() > 0 and w.grad.abs().sum() > 0


def test_patch_pnp_shapes_maps_input_and_errors():
    torch.manual_seed(0)
    b = batch()
    head = PatchPnP(size=32)
    est = head(b["corr"])
    assert est.R.shape == (4, 3, 3) and est.valid.all()
    assert torch.allclose(torch.det(est.R), torch.ones(4), atol=1e-5)
    dense = PatchPnP(in_channels=5, size=16)
    maps = torch.rand(4, 5, 24, 24)
    out = dense(replace(b["corr"], maps=maps, mask=torch.ones(4, 24, 24, dtype=torch.bool)))
    assert out.t.shape == (4, 3)
    with pytest.raises(ValueError, match="gives no maps"):
        dense(b["corr"])
    with pytest.raises(ValueError, match="num_groups"):
        PatchPnP(num_groups=9, size=16)(b["corr"])
    with pytest.raises(ValueError, match="multiple of 8"):
        PatchPnP(size=20)


def test_patch_pnp_learns_a_fixed_batch():
    torch.manual_seed(0)
    first, last = fit_fixed_batch(PatchPnP(size=32, channels=32, fc=(128, 64)), batch(n=8, sigma=2.0, ratio=0.1, seed=3), steps=100, lr=1e-3)
    assert last < 0.3 * first


# ------------------------------------------------------------------ BPnP
def _pnp_problem(N=2, P=20, noise=1.0, seed=0):
    g = torch.Generator().manual_seed(seed)
    K = torch.tensor([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]], dtype=torch.float64).expand(N, 3, 3).clone()
    x3d = (torch.rand(N, P, 3, generator=g, dtype=torch.float64) - 0.5) * 0.2
    y = torch.cat((torch.randn(N, 3, generator=g, dtype=torch.float64) * 0.5, torch.tensor([[0.05, -0.03, 0.8]] * N, dtype=torch.float64)), 1)
    x2d = project(transform(x3d, axis_angle_to_matrix(y[:, :3]), y[:, 3:]), K) + noise * torch.randn(N, P, 2, generator=g, dtype=torch.float64)
    w = torch.rand(N, P, generator=g, dtype=torch.float64) * 0.5 + 0.5
    return x2d, x3d, w, K, y


def test_lm_returns_a_stationary_point_whatever_the_summation_order():
    """The solver converges to rounding, not to where a cost comparison stalled.

    Permuting the points changes only the summation order (as another BLAS kernel or thread
    count does); a stalled LM moved by ~3e-11 under it, enough to break finite differences.
    """
    x2d, x3d, w, K, y_true = _pnp_problem()
    y = levenberg_marquardt(y_true + 0.01, x2d, x3d, w, K)
    perm = torch.randperm(x2d.shape[1], generator=torch.Generator().manual_seed(3))
    y_perm = levenberg_marquardt(y_true + 0.01, x2d[:, perm], x3d[:, perm], w[:, perm], K)
    y_other_start = levenberg_marquardt(y_true - 0.02, x2d, x3d, w, K)
    assert (y - y_perm).abs().max() < 1e-14
    assert (y - y_other_start).abs().max() < 1e-14
    yy = y.clone().requires_grad_()
    grad = torch.autograd.grad(_objective(yy, x2d, x3d, w, K).sum(), yy)[0]
    # per-term gradient magnitude: |w J^T r| summed over the points, ~1e4 here
    J = torch.autograd.functional.jacobian(lambda v: reprojection_residuals(v, x2d, x3d, K).sum((0, 1)), y)  # (2, N, 6)
    scale = (w.sum(1)[:, None] * J.abs().amax(0)).clamp_min(1.0)
    assert (grad.abs() / scale).max() < 1e-12


def test_bpnp_gradients_match_central_finite_differences():
    """IFT gradients vs central differences of the solver in float64, relative error < 1e-5.

    Measured (Intel Xeon, 1 and 2 threads): x2d 1e-9, w 5e-10, x3d 1.5e-7 (truncation: 1e-10 at
    eps = 1e-6). The solver's own rounding enters a difference at ~1e-16 / eps = 1e-12.
    """
    x2d, x3d, w, K, y_true = _pnp_problem()
    ok = torch.ones(2, dtype=torch.bool)
    inputs = {"x2d": x2d.requires_grad_(), "x3d": x3d.requires_grad_(), "w": w.requires_grad_()}
    y = bpnp_solve(inputs["x2d"], inputs["x3d"], inputs["w"], K, y_true + 0.01, ok)
    jac = [torch.autograd.grad(y[0, k], list(inputs.values()), retain_graph=True) for k in range(6)]
    eps = 1e-4
    for name, idx in [("x2d", (0, 3, 1)), ("x3d", (0, 5, 2)), ("w", (0, 7)), ("x2d", (0, 11, 0))]:
        n_i = list(inputs).index(name)
        fd = []
        for s in (1.0, -1.0):
            d = {k: v.detach().clone() for k, v in inputs.items()}
            d[name][idx] += s * eps
            fd.append(bpnp_solve(d["x2d"], d["x3d"], d["w"], K, y.detach(), ok)[0])
        numeric = (fd[0] - fd[1]) / (2 * eps)
        analytic = torch.stack([jac[k][n_i][idx] for k in range(6)])
        assert (numeric - analytic).abs().max() <= 1e-5 * analytic.abs().max(), name
    # instance 1 does not depend on instance 0's points
    assert jac[0][0][1].abs().max() == 0


def test_bpnp_solve_passes_gradcheck():
    """Every input entry at once: x2d, x3d and the weights (no term of the weights is missed)."""
    x2d, x3d, w, K, y_true = _pnp_problem(N=1, P=8)
    ok = torch.ones(1, dtype=torch.bool)
    assert torch.autograd.gradcheck(
        lambda a, b, c: bpnp_solve(a, b, c, K, y_true, ok),
        (x2d.requires_grad_(), x3d.requires_grad_(), w.requires_grad_()),
        eps=1e-6, atol=1e-8, rtol=1e-5,
    )


def test_bpnp_head_recovers_the_pose_and_rejects_outliers():
    b = batch(n=4, sigma=0.0, ratio=0.3, M=60)
    est = BPnP()(b["corr"])
    assert est.valid.all()
    err = add(est.R.double(), est.t.double(), b["R_gt"].double(), b["t_gt"].double(), KP.double().expand(4, 8, 3))
    assert err.max() < 1e-3


def test_bpnp_training_lowers_the_keypoint_reprojection_loss():
    """A learnable correction of noisy 2D hypotheses, trained only through BPnP's pose."""
    torch.manual_seed(0)
    b = batch(n=4, sigma=4.0, ratio=0.0, M=10)
    corr = b["corr"]
    head = BPnP(gate_k=0.0)
    delta = torch.zeros_like(corr.x2d, requires_grad=True)
    opt = torch.optim.Adam([delta], lr=0.5)

    def reproj_loss():
        est = head(replace(corr, x2d=corr.x2d + delta))
        kp_pred = project(transform(KP.expand(4, 8, 3), est.R, est.t), corr.K)
        return (kp_pred - b["kp2d_gt"]).norm(dim=-1).mean()

    first = reproj_loss().item()
    for _ in range(30):
        opt.zero_grad()
        loss = reproj_loss()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first


def test_bpnp_learned_weights_get_gradients():
    torch.manual_seed(0)
    b = batch(n=2, sigma=3.0, ratio=0.2)
    head = BPnP(learn_weights=True)
    assert head.has_weights
    est = head(b["corr"])
    point_matching_loss(est.R, est.t, b["R_gt"], b["t_gt"], KP.expand(2, 8, 3)).mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in head.parameters())
    assert head.weight_net[-1].weight.grad.abs().sum() > 0


# ------------------------------------------------------------------ oracle
def test_oracle_is_exact_without_noise_and_needs_the_inlier_mask():
    b = batch(n=4, sigma=0.0, ratio=0.3)
    est = OraclePnP()(b["corr"])
    err = add(est.R.double(), est.t.double(), b["R_gt"].double(), b["t_gt"].double(), KP.double().expand(4, 8, 3))
    assert est.valid.all() and err.max() < 1e-4
    with pytest.raises(ValueError, match="inlier"):
        OraclePnP()(replace(b["corr"], inlier=None))


# ------------------------------------------------------------------ all heads
HEADS = ["ransac_epnp", "pointnet", "dgpnp", "dgpnp_paper", "patch", "bpnp", "oracle", "cluster"]


@pytest.mark.parametrize("name", HEADS)
def test_every_head_config_shares_the_interface(name):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"pnp={name}", "data=sphere", "model=pnp_stage", "extractor=simulated"])
    head = instantiate(cfg.pnp)
    assert isinstance(head, PnPHead)
    b = batch(n=2, M=40)
    est = head(b["corr"])
    assert est.R.shape == (2, 3, 3) and est.t.shape == (2, 3) and est.valid.shape == (2,)
    if head.differentiable and head.has_weights:
        point_matching_loss(est.R, est.t, b["R_gt"], b["t_gt"], KP.expand(2, 8, 3)).mean().backward()
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())


def test_dgpnp_passes_finite_gradients_to_the_extractor():
    """Gradients reach the hypotheses (an extractor in front trains through DG-PnP)."""
    torch.manual_seed(0)
    b = batch(sigma=0.0, ratio=0.0)  # exact duplicates: zero distances inside each cluster
    x2d = b["corr"].x2d.clone().requires_grad_(True)
    w = b["corr"].weight.clone().requires_grad_(True)
    est = DGPnP(**SMALL_DG)(replace(b["corr"], x2d=x2d, weight=w))
    point_matching_loss(est.R, est.t, b["R_gt"], b["t_gt"], KP.expand(4, 8, 3)).mean().backward()
    assert torch.isfinite(x2d.grad).all() and x2d.grad.abs().sum() > 0
    assert torch.isfinite(w.grad).all()
