"""The learned heads' shared recipe: robust centres, the cluster frame, the rotation prior, the
translation modes, test-time refinement, the rotation term and the per-step schedule."""

import dataclasses
import math

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from datamodules.sphere import SphereDataset, collate_correspondence_samples, cube_keypoints
from dgecn.geometry import axis_angle_to_matrix, egocentric_to_allocentric, project, transform
from dgecn.modules.schedules import warmup_cosine
from dgecn.pnp import DGPnP, PatchPnP, PointNetPnP
from dgecn.pnp.clusters import cluster_frame, meanshift
from dgecn.pnp.decode import affine_rotation, decode_pose, lsq_translation, rot6d_decode, rot6d_encode
from dgecn.pnp.refine import matrix_to_axis_angle, refine_on_centroids

from .conftest import ROOT

KP = torch.as_tensor(cube_keypoints()).float()


def batch(n=8, sigma=2.0, ratio=0.3, seed=0, M=100, stream=7):
    ds = SphereDataset(n, sigma, ratio, num_hypotheses=M, seed=seed, stream=stream)
    return collate_correspondence_samples([ds[i] for i in range(n)])


def rot_deg(R1, R2):
    c = (((R1.transpose(-1, -2) @ R2).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
    return torch.rad2deg(torch.arccos(c))


def drop_outliers(corr):
    return dataclasses.replace(corr, valid=corr.valid & corr.inlier)


# ------------------------------------------------------------------ robust centres
def test_meanshift_finds_the_inlier_mean_among_uniform_outliers():
    g = torch.Generator().manual_seed(0)
    inl = torch.randn(16, 70, 2, generator=g) * 3.0 + torch.tensor([120.0, 90.0])
    out = torch.rand(16, 30, 2, generator=g) * torch.tensor([640.0, 480.0])
    x = torch.cat((inl, out), 1)
    c, sigma, member = meanshift(x, torch.ones(16, 100), torch.full((16,), 100.0))
    true_mean = inl.mean(1)
    assert (c - true_mean).norm(dim=-1).max() < 0.5  # pixels
    assert (x.mean(1) - true_mean).norm(dim=-1).min() > 30  # the plain mean is pulled away
    assert torch.allclose(sigma, torch.full_like(sigma, 3.0), rtol=0.2)
    assert member[:, :70].min() > 0.2 and member[:, 70:].median() < 1e-3


def test_meanshift_is_differentiable_and_ignores_zero_weights():
    x = (torch.randn(4, 20, 2) * 2 + 50).requires_grad_(True)
    w = torch.ones(4, 20).requires_grad_(True)
    c, _, _ = meanshift(x, w, torch.full((4,), 100.0))
    c.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0 and torch.isfinite(w.grad).all()
    junk = torch.cat((x.detach(), torch.full((4, 5, 2), 1e4)), 1)
    wj = torch.cat((torch.ones(4, 20), torch.zeros(4, 5)), 1)
    c2, _, m2 = meanshift(junk, wj, torch.full((4,), 100.0))
    assert torch.allclose(c2, c.detach(), atol=1e-4) and (m2[:, 20:] == 0).all()


def test_cluster_frame_centres_the_keypoints_and_weights_groups():
    b = batch(sigma=1.0)
    fr = cluster_frame(b["corr"])
    assert (fr.centroid - b["kp2d_gt"]).norm(dim=-1).max() < 1.0
    assert torch.allclose(fr.uv.mean(1), torch.zeros(8, 2), atol=0.05)  # centred, unit RMS (in virtual coordinates)
    assert torch.allclose(fr.uv.square().sum(-1).mean(1), torch.ones(8), atol=0.1)
    assert torch.allclose(fr.group_weight.sum(1), torch.ones(8))
    assert torch.allclose(fr.rho, torch.full((8,), math.sqrt(0.75)), atol=1e-5)  # the cube corners' RMS radius
    # the depth the frame suggests is within ~20 % of the true depth of the cube's centre
    assert ((fr.depth / b["t_gt"].norm(dim=-1)) - 1).abs().max() < 0.2


# ------------------------------------------------------------------ decoding
@pytest.mark.parametrize("mode", ["rows", "cols"])
def test_rot6d_modes_round_trip(mode):
    R = axis_angle_to_matrix(torch.randn(10, 3))
    assert torch.allclose(rot6d_decode(rot6d_encode(R, mode), mode), R, atol=1e-5)


def test_affine_rotation_is_the_allocentric_rotation_of_a_distant_object():
    b = batch(sigma=0.0, ratio=0.0)
    corr = b["corr"]
    # push the objects far away (weak perspective), keeping their directions
    t_far = b["t_gt"] * 40
    x2d = project(transform(KP, b["R_gt"], t_far), corr.K)[:, :, None].expand_as(corr.x2d).contiguous()
    fr = cluster_frame(dataclasses.replace(corr, x2d=x2d, roi_scale=corr.roi_scale / 40))
    B = affine_rotation(fr)
    R_allo = egocentric_to_allocentric(b["R_gt"], t_far)
    rows = R_allo[:, :2]
    cos = torch.nn.functional.cosine_similarity(B, rows, dim=-1)
    assert cos.min() > 0.999


def test_lsq_translation_recovers_t_given_the_rotation():
    b = batch(sigma=0.0, ratio=0.3)
    fr = cluster_frame(b["corr"])
    t = lsq_translation(b["R_gt"], fr, b["corr"].K, b["t_gt"] + torch.tensor([0.5, -0.3, 1.0]))
    assert (t - b["t_gt"]).norm(dim=-1).max() < 1e-3  # metres; the ridge toward t_prev is 1e-6 of the curvature


def test_decode_pose_lsq_with_the_true_rotation_is_exact():
    b = batch(sigma=0.0, ratio=0.3)
    corr = b["corr"]
    fr = cluster_frame(corr)
    t_mean = b["t_gt"]  # the cube is centred on its keypoints: X_mean = 0
    R_allo = egocentric_to_allocentric(b["R_gt"], t_mean)
    R, t = decode_pose(rot6d_encode(R_allo, "rows"), torch.zeros(8, 3), corr, fr, "rows", "lsq")
    assert rot_deg(R, b["R_gt"]).max() < 0.05 and (t - b["t_gt"]).norm(dim=-1).max() < 2e-3


def _surface_feat(corr, z_surface):
    """``corr`` with every hypothesis' 3D point at depth ``z_surface (N,)`` (1 mm of spread)."""
    N, G, M = corr.num_instances, corr.num_groups, corr.num_hypotheses
    feat = torch.zeros(N, G, M, 6)
    feat[..., 2] = z_surface.view(N, 1, 1) + 1e-3 * torch.randn(N, G, M, generator=torch.Generator().manual_seed(0))
    return dataclasses.replace(corr, feat=feat)


def test_depth_translation_takes_its_depth_from_the_points_where_lsq_takes_it_from_the_spread():
    b = batch(sigma=0.0, ratio=0.0)
    corr = b["corr"]
    R_allo = egocentric_to_allocentric(b["R_gt"], b["t_gt"])  # the cube is centred on its keypoints: X_mean = 0
    rot6d = rot6d_encode(R_allo, "rows")
    # the keypoints drawn 20 % too far apart around their mean: lsq puts the object 20 % nearer
    c = corr.x2d.mean((1, 2), keepdim=True)
    wide = dataclasses.replace(corr, x2d=c + 1.2 * (corr.x2d - c))
    offset = 0.04  # metres from the (fake) visible surface to the centre
    wide = _surface_feat(wide, b["t_gt"][:, 2] - offset)
    fr = cluster_frame(wide)
    _, t_lsq = decode_pose(rot6d, torch.zeros(8, 3), wide, fr, "rows", "lsq")
    delta = torch.zeros(8, 3)
    delta[:, 2] = offset / fr.rho
    R, t = decode_pose(rot6d, delta, wide, fr, "rows", "depth")
    rel_lsq = (t_lsq[:, 2] / b["t_gt"][:, 2] - 1).abs()
    assert rel_lsq.min() > 0.1  # the keypoints' spread misleads lsq ...
    assert (t[:, 2] - b["t_gt"][:, 2]).abs().max() < 2e-3  # ... the depth map does not (metres)
    # the ray is lsq's: the object's direction from the camera is unchanged
    assert torch.allclose(t / t.norm(dim=-1, keepdim=True), t_lsq / t_lsq.norm(dim=-1, keepdim=True), atol=1e-4)
    assert rot_deg(R, b["R_gt"]).max() < 0.5  # degrees (the widened centroids move the ray a little)
    # the offset is regressed, in units of rho: a zero offset lands on the surface
    _, t0 = decode_pose(rot6d, torch.zeros(8, 3), wide, fr, "rows", "depth")
    assert torch.allclose(t0[:, 2], b["t_gt"][:, 2] - offset, atol=2e-3)
    # the median ignores a third of the points at a wrong depth (the background seen at the mask's edge)
    bad = wide.feat.clone()
    bad[:, :, : wide.num_hypotheses // 3, 2] += 0.5
    _, t_bad = decode_pose(rot6d, delta, dataclasses.replace(wide, feat=bad), fr, "rows", "depth")
    assert (t_bad[:, 2] - b["t_gt"][:, 2]).abs().max() < 5e-3


def test_depth_translation_keeps_lsq_where_no_depth_is_known_and_needs_the_points():
    b = batch(sigma=0.0, ratio=0.0)
    corr = _surface_feat(b["corr"], b["t_gt"][:, 2])
    corr.feat[:3, ..., 2] = 0.0  # the DRN removed every pixel of three instances
    fr = cluster_frame(corr)
    rot6d = rot6d_encode(egocentric_to_allocentric(b["R_gt"], b["t_gt"]), "rows")
    delta = torch.full((8, 3), 0.5)
    _, t_lsq = decode_pose(rot6d, delta, corr, fr, "rows", "lsq")
    _, t = decode_pose(rot6d, delta, corr, fr, "rows", "depth")
    assert torch.equal(t[:3], t_lsq[:3]) and not torch.allclose(t[3:], t_lsq[3:])
    with pytest.raises(ValueError, match="pnp.translation=depth"):
        decode_pose(rot6d, delta, dataclasses.replace(corr, feat=None), fr, "rows", "depth")


def test_pose_options_are_checked_by_name():
    for opt, bad in (("rot6d", "quat"), ("translation", "roi"), ("robust_init", "median"), ("rot_init", "kabsch"), ("refine", "lm")):
        with pytest.raises(ValueError, match=f"pnp.{opt}"):
            DGPnP(**{opt: bad})


# ------------------------------------------------------------------ refinement
def test_refine_on_centroids_converges_from_a_wrong_start():
    b = batch(sigma=0.0, ratio=0.3)
    fr = cluster_frame(b["corr"])
    dR = axis_angle_to_matrix(torch.tensor([[0.2, -0.15, 0.1]]).expand(8, 3))  # ~15 degrees
    R0, t0 = b["R_gt"] @ dR, b["t_gt"] + torch.tensor([0.2, -0.1, 0.4])
    R, t, ok = refine_on_centroids(R0, t0, fr, b["corr"].K, iterations=20, differentiable=False)
    assert ok.all() and rot_deg(R, b["R_gt"]).max() < 0.05 and (t - b["t_gt"]).norm(dim=-1).max() < 1e-3


def test_refine_gn_with_depth_translation_refines_the_rotation_and_keeps_the_depth():
    """pnp.refine=gn re-solves the pose on the centroids, then puts the object back at the depth
    map's range on the refined ray: the keypoints' spread (20 % too wide, so 20 % too near for
    LM alone) sets the rotation, not the depth."""
    b = batch(sigma=0.0, ratio=0.0)
    c = b["corr"].x2d.mean((1, 2), keepdim=True)
    wide = dataclasses.replace(b["corr"], x2d=c + 1.2 * (b["corr"].x2d - c))
    corr = _surface_feat(wide, b["t_gt"][:, 2])
    torch.manual_seed(0)
    head = DGPnP(k=6, edge_dims=(16, 16), point_dim=16, emb_dim=32, keypoint_dim=16, fc=(32, 16), translation="depth").eval()
    with torch.no_grad():
        plain = head(corr)
        head.refine = "gn"
        refined = head(corr)
        head.translation = "lsq"
        lm_alone = head(corr)
    err_plain, err_refined = rot_deg(plain.R, b["R_gt"]), rot_deg(refined.R, b["R_gt"])
    assert err_plain.mean() > 1.0 and err_refined.max() < 0.5 * err_plain.mean()  # degrees
    assert torch.allclose(refined.R, lm_alone.R)  # the same LM solution ...
    assert ((lm_alone.t[:, 2] / b["t_gt"][:, 2]) - 1).abs().min() > 0.1  # ... whose range the spread misleads
    # the range is the depth map's: the surface at t_gt's depth + the head's (untrained, small) offset
    assert torch.allclose(refined.t[:, 2], plain.t[:, 2], rtol=0.02)
    assert (refined.t[:, 2] / b["t_gt"][:, 2] - 1).abs().max() < 0.05


def test_refined_pose_carries_gradients_to_the_hypotheses():
    b = batch(sigma=2.0, ratio=0.1, n=4)
    x2d = b["corr"].x2d.clone().requires_grad_(True)
    head = DGPnP(k=6, edge_dims=(16, 16), point_dim=16, emb_dim=32, keypoint_dim=16, fc=(32, 16), refine="gn").eval()
    est = head(dataclasses.replace(b["corr"], x2d=x2d))
    est.t.sum().backward()
    assert torch.isfinite(x2d.grad).all() and x2d.grad.abs().sum() > 0


def test_matrix_to_axis_angle_inverts_axis_angle_to_matrix():
    aa = torch.randn(20, 3)
    aa = aa / aa.norm(dim=-1, keepdim=True) * torch.rand(20, 1) * 3.0
    assert torch.allclose(matrix_to_axis_angle(axis_angle_to_matrix(aa)), aa, atol=1e-4)


# ------------------------------------------------------------------ robust pooling
def test_pointnet_pooled_codes_barely_change_when_the_outliers_are_removed():
    b = batch(sigma=2.0, ratio=0.3, n=8)
    torch.manual_seed(0)
    head = PointNetPnP(hidden=64, fc=(64, 32)).eval()
    full, clean = b["corr"], drop_outliers(b["corr"])
    with torch.no_grad():
        a = head.pooled(full, head.frame(full))
        c = head.pooled(clean, head.frame(clean))
    rel = (a - c).norm() / c.norm()
    assert rel < 0.02  # measured 0.3 %; Single-Stage's plain max-pool changed 53 % (docs/fig5_cpu.md)


def test_dgpnp_pose_barely_changes_when_the_outliers_are_removed():
    b = batch(sigma=2.0, ratio=0.3, n=8)
    torch.manual_seed(0)
    head = DGPnP(k=6, edge_dims=(16, 16), point_dim=32, emb_dim=64, keypoint_dim=16, fc=(32, 16)).eval()
    with torch.no_grad():
        e1, e2 = head(b["corr"]), head(drop_outliers(b["corr"]))
    assert rot_deg(e1.R, e2.R).max() < 1.0 and (e1.t - e2.t).norm(dim=-1).max() < 0.02


@pytest.mark.parametrize("cls", [PointNetPnP, PatchPnP, DGPnP])
def test_the_prior_alone_is_already_a_pose(cls):
    """At initialisation (small output weights) the affine prior + least squares give a pose
    within a few degrees: the network learns a correction, not the geometry from nothing."""
    b = batch(sigma=2.0, ratio=0.3, n=8)
    torch.manual_seed(0)
    kw = dict(size=32, channels=32, fc=(64, 32)) if cls is PatchPnP else {}
    head = cls(**kw).eval()
    with torch.no_grad():
        est = head(b["corr"])
    assert rot_deg(est.R, b["R_gt"]).median() < 10 and (est.t - b["t_gt"]).norm(dim=-1).median() < 0.2


# ------------------------------------------------------------------ loss and schedule
def test_rotation_term_adds_the_rotation_only_point_matching_loss():
    from dgecn.modules import PnPStage
    from dgecn.modules.base import PoseTargets
    from dgecn.objects import ObjectModel
    from dgecn.pnp import PoseEstimate

    objects = {1: ObjectModel(obj_id=1, name="cube", points=KP, diameter=math.sqrt(3.0))}
    R = torch.eye(3)[None]
    t_gt = torch.tensor([[0.0, 0.0, 5.0]])
    est = PoseEstimate(R=R, t=t_gt + torch.tensor([[0.1, 0.0, 0.0]]), valid=torch.ones(1, dtype=torch.bool))
    targets = PoseTargets(R=R, t=t_gt, obj_id=torch.tensor([1]), K=torch.eye(3)[None])
    plain = PnPStage(head=DGPnP(), objects=objects, rotation_term=0.0).pose_loss(est, targets)
    both = PnPStage(head=DGPnP(), objects=objects, rotation_term=1.0).pose_loss(est, targets)
    assert torch.allclose(plain, torch.tensor(0.1)) and torch.allclose(both, plain)  # the rotation is right
    R_bad = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, 0.1]]))
    est2 = dataclasses.replace(est, R=R_bad)
    d_rot = (transform(KP, R_bad, t_gt) - transform(KP, R, t_gt)).norm(dim=-1).mean()
    both2 = PnPStage(head=DGPnP(), objects=objects, rotation_term=1.0).pose_loss(est2, targets)
    plain2 = PnPStage(head=DGPnP(), objects=objects, rotation_term=0.0).pose_loss(est2, targets)
    assert torch.allclose(both2 - plain2, d_rot, atol=1e-6)
    with pytest.raises(ValueError, match="model.rotation_term"):
        PnPStage(head=DGPnP(), objects=objects, rotation_term=-1.0)


def test_per_step_schedule_reaches_its_floor():
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([p], lr=2e-3)
    sched = warmup_cosine(opt, total_steps=100, warmup=0.05, floor=0.01)
    lrs = []
    for _ in range(100):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(2e-3 / 5) and max(lrs) == pytest.approx(2e-3)
    assert opt.param_groups[0]["lr"] == pytest.approx(2e-5)  # 1 % of the base after the last step
    assert all(a >= b for a, b in zip(lrs[5:], lrs[6:]))  # monotone after the warm-up


def test_every_learned_head_config_composes_with_the_recipe_and_the_paper_set():
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        for name in ("dgpnp", "pointnet", "patch"):
            cfg = compose("train", overrides=["experiment=sphere", f"pnp={name}", "pnp.rot6d=cols"])
            head = instantiate(cfg.pnp)
            assert (head.robust_init, head.rot6d, head.rot_init, head.translation) == ("meanshift", "cols", "affine", "lsq")
        cfg = compose("train", overrides=["experiment=sphere", "pnp=dgpnp_paper"])
        paper = instantiate(cfg.pnp)
        assert (paper.robust_init, paper.rot6d, paper.rot_init, paper.translation, paper.graph_points) == ("none", "cols", "none", "site", None)
        cfg = compose("train", overrides=["experiment=sphere"])
        assert cfg.model.scheduler_interval == "step" and cfg.model.rotation_term == 1.0


@pytest.mark.parametrize(("overrides", "translation"), [
    ([], "depth"),  # python train.py: extractor=dgecn pnp=dgpnp (conf/pairing/dgecn_dgpnp.yaml)
    (["pnp.translation=lsq"], "lsq"),  # the command line wins over the pair's setting
    (["extractor=pvnet"], "lsq"),  # no depth in its hypotheses
    (["pnp=pointnet"], "lsq"),
    (["experiment=table4", "depth_ablation=both"], "depth"),
    (["experiment=table4", "depth_ablation=extractor_only"], "lsq"),  # DG-PnP without depth reads none for its translation either
    (["experiment=table4", "depth_ablation=none"], "lsq"),
    (["experiment=table1", "table1_row=pvnet"], "lsq"),
    (["experiment=table1", "table1_row=dgecn"], "depth"),
    (["experiment=sphere"], "lsq"),
])
def test_the_dgecn_dgpnp_pair_takes_its_translation_depth_from_the_depth_map(overrides, translation):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        assert compose("train", overrides=[*overrides, "paths.output_dir=unused"]).pnp.translation == translation


@pytest.mark.parametrize(("overrides", "refine"), [
    ([], "gn"),  # python train.py: the pair refines DG-PnP's pose at val/test (conf/pairing/dgecn_dgpnp.yaml)
    (["pnp.refine=none"], "none"),  # the command line wins over the pair's setting
    (["pnp=pointnet"], "none"),  # the other heads keep the recipe's
    (["pnp=ransac_epnp"], True),  # ... or their own (RANSAC's LM on the inliers)
    (["profile=cpu_long"], "gn"),  # the long schedule: the 30-min default's head and refinement
    (["profile=cpu"], "none"),  # the profiles and tables measured as the paper's method
    (["profile=paper"], "none"),
    (["experiment=table4"], "none"),
    (["experiment=table1", "table1_row=dgecn"], "none"),
    (["experiment=table1", "table1_row=dgecn", "pnp=ransac_epnp"], True),
])
def test_the_dgecn_dgpnp_pair_refines_its_pose_outside_the_papers_settings(overrides, refine):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        assert compose("train", overrides=[*overrides, "paths.output_dir=unused"]).pnp.refine == refine


def test_cluster_pnp_is_near_exact_without_noise_and_has_no_weights():
    from dgecn.pnp import ClusterPnP

    b = batch(sigma=0.0, ratio=0.3)
    head = ClusterPnP(refine="gn")
    assert not head.has_weights
    est = head.train()(b["corr"])  # refines in training mode too: nothing is trained
    assert rot_deg(est.R, b["R_gt"]).max() < 0.05 and (est.t - b["t_gt"]).norm(dim=-1).max() < 1e-3
    with pytest.raises(ValueError, match="pnp.rot_init must be 'affine'"):
        ClusterPnP(rot_init="none")
