"""``model.test_refine=icp``: the pose aligned by ICP with the RoI's dense depth points
(``dgecn.pnp.icp_refine``), and ``Correspondences.surface``, the points it reads."""

import math

import pytest
import torch

from dgecn.extractors import Correspondences, DGECNExtractor
from dgecn.geometry import axis_angle_to_matrix
from dgecn.metrics.functional import add, adi, rotation_error
from dgecn.modules import DGECN
from dgecn.pnp import RansacEPnP
from dgecn.pnp.icp_refine import nearest_model_points, refine_icp, rigid_fit, start_rotations, subsample_valid

from .test_depth_refine import K1, box_surface, estimates_without_and_with, pixels_of, ray_box_front, visible_gt_points
from .test_dgecn import SMALL

ICP = {"iterations": 20, "points": 500, "max_points": 256, "trim": 1.0, "accept_ratio": 0.5, "starts": 1, "start_angle": 0.5}


def test_rigid_fit_recovers_a_motion_and_ignores_zero_weights():
    g = torch.Generator().manual_seed(0)
    src = torch.rand(2, 50, 3, generator=g) - 0.5
    R = axis_angle_to_matrix(torch.tensor([[0.3, -0.8, 0.5], [2.5, 0.1, -0.4]]))
    t = torch.tensor([[0.1, -0.2, 0.7], [0.0, 0.05, 1.2]])
    dst = src @ R.transpose(1, 2) + t[:, None]
    w = torch.ones(2, 50)
    dst[:, :10] += 5.0  # outliers with no weight
    w[:, :10] = 0.0
    R_fit, t_fit = rigid_fit(src, dst, w)
    assert torch.allclose(R_fit, R, atol=1e-4) and torch.allclose(t_fit, t, atol=1e-4)
    assert torch.allclose(torch.linalg.det(R_fit), torch.ones(2))
    # a reflection fits mirrored points best; the fit stays a rotation
    R_m, _ = rigid_fit(src, src * torch.tensor([1.0, 1.0, -1.0]), torch.ones(2, 50))
    assert torch.allclose(torch.linalg.det(R_m), torch.ones(2), atol=1e-5)
    R0, t0 = rigid_fit(src, dst, torch.zeros(2, 50))
    assert torch.equal(R0, torch.eye(3).expand(2, 3, 3)) and torch.equal(t0, torch.zeros(2, 3))


def test_nearest_model_points_is_the_exhaustive_nearest_in_any_chunking():
    g = torch.Generator().manual_seed(1)
    q, p = torch.rand(3, 37, 3, generator=g), torch.rand(3, 53, 3, generator=g)
    d_full = (q[:, :, None] - p[:, None]).norm(dim=-1)
    d, i = nearest_model_points(q, p, chunk=5)
    assert torch.allclose(d, d_full.min(-1).values, atol=1e-6) and torch.equal(i, d_full.argmin(-1))


def test_subsample_valid_spreads_over_the_valid_points_only():
    pts = torch.arange(30, dtype=torch.float32).view(1, 10, 3).repeat(2, 1, 1)
    valid = torch.tensor([[True] * 10, [False, True, False, True, True, False, True, True, True, False]])
    sub, keep = subsample_valid(pts, valid, 3)
    assert sub.shape == (2, 3, 3) and keep.all()
    assert sub[0, :, 0].tolist() == [0.0, 12.0, 24.0]  # every 4th of 10 (ceil(10 / 3))
    assert sub[1, :, 0].tolist() == [3.0, 12.0, 21.0]  # every 2nd of the 6 valid: rows 1, 4, 7
    sub, keep = subsample_valid(pts, valid, 20)  # fewer than max_points: all the valid ones, padding marked
    assert sub.shape == (2, 10, 3) and keep.sum(1).tolist() == [10, 6] and torch.equal(sub[1][keep[1]], pts[1][valid[1]])


def box_view(R: torch.Tensor, t: torch.Tensor, size=(0.2, 0.1, 0.05)) -> torch.Tensor:
    """The camera-frame front surface of a box at ``(R, t)`` on a 2-pixel grid (ray casting)."""
    c = (K1 @ t) / t[2]
    obs = ray_box_front(R, t, size, pixels_of(c[:2], 90.0, 2.0))
    return obs[~obs.isnan().any(1)]


def test_icp_brings_a_turned_and_shifted_box_back_to_the_surface_it_sees():
    """A box (20 x 10 x 5 cm) seen from the front; the pose starts 15 deg and 2 cm off: ICP on
    its visible surface gets within 1 deg and 2 mm. Far-off points marked invalid are ignored."""
    size = (0.2, 0.1, 0.05)
    R_gt = axis_angle_to_matrix(torch.tensor([0.5, 0.4, 0.2]))
    t_gt = torch.tensor([0.03, -0.02, 0.7])
    obs = box_view(R_gt, t_gt, size)
    bad = torch.tensor([[0.0, 0.0, 0.2]] * 5)
    obs_all = torch.cat((obs, bad))[None]
    valid = (torch.arange(obs_all.shape[1]) < obs.shape[0])[None]
    R0 = axis_angle_to_matrix(torch.tensor([0.0, math.radians(15), 0.0])) @ R_gt
    t0 = t_gt + torch.tensor([0.015, 0.0, 0.013])
    pts = box_surface(size, 3000)[None]
    R, t, ok = refine_icp(R0[None], t0[None], pts, obs_all, valid, iterations=30)
    assert ok.all()
    assert math.degrees(float(rotation_error(R0[None], R_gt[None]))) > 14
    assert math.degrees(float(rotation_error(R, R_gt[None]))) < 1.0 and (t[0] - t_gt).norm() < 2e-3
    # trimming the farthest 20 % of the pairs converges as well
    R, t, ok = refine_icp(R0[None], t0[None], pts, obs_all, valid, iterations=30, trim=0.8)
    assert ok.all() and math.degrees(float(rotation_error(R, R_gt[None]))) < 1.5 and (t[0] - t_gt).norm() < 3e-3


def test_icp_keeps_the_pose_without_enough_points_or_a_clearly_better_fit_and_names_bad_options():
    size = (0.2, 0.1, 0.05)
    R_gt, t_gt = axis_angle_to_matrix(torch.tensor([0.5, 0.4, 0.2])), torch.tensor([0.0, 0.0, 0.7])
    obs = box_view(R_gt, t_gt, size)[None]
    pts = box_surface(size, 3000)[None]
    R0 = axis_angle_to_matrix(torch.tensor([0.0, math.radians(10), 0.0])) @ R_gt
    t0 = (t_gt + 0.01)[None]
    few = torch.zeros(1, obs.shape[1], dtype=torch.bool)
    few[0, :19] = True  # 19 < min_points
    R, t, ok = refine_icp(R0[None], t0, pts, obs, few, iterations=5)
    assert not ok.any() and torch.equal(R, R0[None]) and torch.equal(t, t0)
    # the fit improves, but not to below a millionth of the start's RMS distance: kept
    R, t, ok = refine_icp(R0[None], t0, pts, obs, torch.ones(1, obs.shape[1], dtype=torch.bool), iterations=5, accept_ratio=1e-6)
    assert not ok.any() and torch.equal(R, R0[None])
    R_e, t_e, ok_e = refine_icp(torch.zeros(0, 3, 3), torch.zeros(0, 3), pts[:0], obs[:0], few[:0], iterations=5)  # no instance
    assert R_e.shape == (0, 3, 3) and t_e.shape == (0, 3) and ok_e.shape == (0,)
    for kw, name in (({"iterations": 0}, "iterations"), ({"iterations": 3, "trim": 0.0}, "trim"), ({"iterations": 3, "accept_ratio": 0.0}, "accept_ratio"),
                     ({"iterations": 3, "max_points": 0}, "max_points"), ({"iterations": 3, "starts": 0}, "starts")):
        with pytest.raises(ValueError, match=f"model.icp_refine.{name}"):
            refine_icp(R0[None], t0, pts, obs, few, **kw)


def test_start_rotations_are_the_identity_then_turns_by_the_angle_about_spread_axes():
    D = start_rotations(13, 0.5, torch.float64)
    assert D.shape == (13, 3, 3) and torch.equal(D[0], torch.eye(3, dtype=torch.float64))
    assert torch.allclose(D.transpose(1, 2) @ D, torch.eye(3, dtype=torch.float64).expand(13, 3, 3), atol=1e-12)
    assert torch.allclose(torch.linalg.det(D), torch.ones(13, dtype=torch.float64))
    angle = rotation_error(D, torch.eye(3, dtype=torch.float64).expand(13, 3, 3))
    assert torch.allclose(angle[1:], torch.full((12,), 0.5, dtype=torch.float64), atol=1e-9) and angle[0] == 0
    # the axes (the rotations' fixed directions) are spread: no two within 30 deg of each other
    axes = torch.stack((D[1:, 2, 1] - D[1:, 1, 2], D[1:, 0, 2] - D[1:, 2, 0], D[1:, 1, 0] - D[1:, 0, 1]), 1)
    axes = torch.nn.functional.normalize(axes, dim=1)
    cos = (axes @ axes.T).fill_diagonal_(-1.0)
    assert cos.max() < math.cos(math.radians(30))
    assert torch.equal(start_rotations(1, 0.5), torch.eye(3)[None])
    with pytest.raises(ValueError, match="model.icp_refine.starts must be >= 1, got 0"):
        start_rotations(0, 0.5)


def test_icp_from_several_starts_escapes_the_local_minimum_one_start_falls_in(dm, batch):
    """The synth models and their GT depth, each GT pose turned 40 deg: ICP from the pose alone
    leaves one of the asymmetric instances seen well (a drill) over 15 deg off; from 13 starts (the
    pose and 12 turns of 0.5 rad) every one is within 6 deg, each instance fitting its surface about
    as well as from the one start or better. ``starts=1`` is the one-start ICP, bit for bit."""
    targets, points, _, obs, valid = visible_gt_points(dm, batch)
    seen = valid.sum(1) >= 100
    assert seen.sum() >= 4
    g = torch.Generator().manual_seed(0)
    axis = torch.nn.functional.normalize(torch.randn(targets.obj_id.shape[0], 3, generator=g), dim=1)
    R0 = axis_angle_to_matrix(axis * math.radians(40)) @ targets.R
    R1, t1, ok1 = refine_icp(R0, targets.t, points, obs, valid, 30, max_points=256, accept_ratio=1.0)
    R1s, t1s, ok1s = refine_icp(R0, targets.t, points, obs, valid, 30, max_points=256, accept_ratio=1.0, starts=1)
    assert torch.equal(R1, R1s) and torch.equal(t1, t1s) and torch.equal(ok1, ok1s)
    Rm, tm, okm = refine_icp(R0, targets.t, points, obs, valid, 30, max_points=256, accept_ratio=1.0, starts=13, start_angle=0.5)
    assert okm[seen].all()

    def rms(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        d, _ = nearest_model_points((obs - t[:, None]) @ R, points)
        w = valid.float()
        return ((d.square() * w).sum(1) / w.sum(1).clamp_min(1)).sqrt()

    assert (rms(Rm, tm)[seen] <= rms(R1, t1)[seen] + 1e-4).all()  # the choice reads the 256 points ICP used: 0.1 mm slack on all
    sym = torch.tensor([dm.objects[int(o)].symmetric for o in targets.obj_id])
    err1, errm = (torch.rad2deg(rotation_error(R, targets.R)) for R in (R1, Rm))
    keep = seen & ~sym  # the asymmetric objects: their rotation error is defined without the symmetries
    assert keep.sum() >= 3
    assert err1[keep].max() > 15 and errm[keep].max() < 6


def test_on_the_synth_views_gt_depth_brings_turned_poses_back(dm, batch):
    """The real models and each instance's visible pixels of the rendered GT depth: GT poses
    turned 8 deg and moved 1 cm come back to a median ADD(-S) error of under 2.5 mm (from over
    5 mm), each closer; one seen on fewer than ``min_points`` pixels keeps its pose (the data's
    ``min_visib_fract`` leaves no such sliver: instance 0 again, on 10 of its pixels)."""
    targets, points, _, obs, valid = visible_gt_points(dm, batch)
    seen = valid.sum(1) >= 100
    assert seen.sum() >= 4
    g = torch.Generator().manual_seed(0)
    axis = torch.nn.functional.normalize(torch.randn(targets.obj_id.shape[0], 3, generator=g), dim=1)
    R0 = axis_angle_to_matrix(axis * math.radians(8)) @ targets.R
    t0 = targets.t + 0.01 * torch.nn.functional.normalize(torch.randn(targets.obj_id.shape[0], 3, generator=g), dim=1)
    R, t, ok = refine_icp(R0, t0, points, obs, valid, 30, max_points=256)
    assert ok[seen].all()
    few = valid[:1].clone()
    few[:, 10:] = False
    R_few, t_few, ok_few = refine_icp(R0[:1], t0[:1], points[:1], obs[:1], few, 30, max_points=256)
    assert ok[0] and not ok_few.any() and torch.equal(R_few, R0[:1]) and torch.equal(t_few, t0[:1])

    def add_s(Rp: torch.Tensor, tp: torch.Tensor) -> torch.Tensor:
        errs = []
        for n in range(targets.obj_id.shape[0]):
            obj = dm.objects[int(targets.obj_id[n])]
            f = adi if obj.symmetric else add
            errs.append(f(Rp[n : n + 1], tp[n : n + 1], targets.R[n : n + 1], targets.t[n : n + 1], obj.points.float())[0])
        return torch.stack(errs)

    before, after = add_s(R0, t0)[seen], add_s(R, t)[seen]
    assert before.median() > 5e-3 and after.median() < 2.5e-3 and (after < before).all()


def test_the_module_refines_with_icp_and_names_a_wrong_option(dm, batch):
    """``model.test_refine=icp`` changes some poses of the GT instances with the GT depth, keeps
    every instance's validity, loads the other setting's state dict; a bad value, an extractor
    without depth and a missing option are named."""
    kw = dict(test_instances="gt", test_depth="gt", icp_refine=ICP)

    a, b = estimates_without_and_with(dm, batch, "icp", **kw)
    assert torch.equal(a.valid, b.valid) and a.valid.any()
    moved = (a.t - b.t).norm(dim=1) > 1e-4
    assert moved.any()  # an untrained head is far off: ICP moves some of its poses, and they stay rotations
    assert torch.isfinite(b.R).all() and torch.allclose(torch.linalg.det(b.R[b.valid]), torch.ones(int(b.valid.sum())), atol=1e-4)
    with pytest.raises(ValueError, match="model.test_refine must be none, depth or icp, got 'rgbd'"):
        DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects, test_refine="rgbd")
    with pytest.raises(ValueError, match="model.test_refine=icp compares the model with the 3D points"):
        DGECN(lambda objects: DGECNExtractor(objects, **{**SMALL, "use_depth": False}), RansacEPnP(), dm.objects, test_refine="icp", icp_refine=ICP)
    with pytest.raises(ValueError, match="model.icp_refine needs exactly iterations, points, max_points, trim, accept_ratio, starts, start_angle"):
        DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects, test_refine="icp", icp_refine={"iterations": 3})
    for bad in ({"trim": 1.5}, {"starts": 0}):
        with pytest.raises(ValueError, match=r"model.icp_refine: iterations, points, max_points and starts >= 1, trim in \(0, 1\]"):
            DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects, test_refine="icp", icp_refine={**ICP, **bad})


def test_correspondences_surface_needs_the_dense_forms_mask():
    N, G, M = 2, 3, 4
    base = dict(x2d=torch.zeros(N, G, M, 2), x3d=torch.zeros(N, G, M, 3), weight=torch.ones(N, G, M), valid=torch.ones(N, G, M, dtype=torch.bool),
                K=K1.expand(N, 3, 3), roi_center=torch.zeros(N, 2), roi_scale=torch.ones(N), obj_id=torch.ones(N, dtype=torch.long))
    ok = Correspondences(**base, mask=torch.ones(N, 8, 8, dtype=torch.bool), surface=torch.zeros(N, 3, 8, 8))
    assert Correspondences.stack([ok, ok]).surface.shape == (4, 3, 8, 8)
    with pytest.raises(ValueError, match=r"Correspondences.surface must be \(N, 3, h, w\)"):
        Correspondences(**base, mask=torch.ones(N, 8, 8, dtype=torch.bool), surface=torch.zeros(N, 2, 8, 8))
    with pytest.raises(ValueError, match="needs a mask of shape"):
        Correspondences(**base, surface=torch.zeros(N, 3, 8, 8))
    with pytest.raises(ValueError, match="needs a mask of shape"):
        Correspondences(**base, mask=torch.ones(N, 4, 4, dtype=torch.bool), surface=torch.zeros(N, 3, 8, 8))
