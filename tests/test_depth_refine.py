"""``model.test_refine=depth``: the pose moved along its ray until the model rendered at it meets
the observed surface points in depth (``dgecn.pnp.depth_refine``)."""

import math

import pytest
import torch

from dgecn.extractors import DGECNExtractor
from dgecn.geometry import axis_angle_to_matrix, project
from dgecn.modules import DGECN, pose_targets
from dgecn.objects import ObjectTable
from dgecn.pnp import DGPnP, RansacEPnP
from dgecn.pnp.depth_refine import refine_depth_along_ray, render_depth

from .test_dgecn import SMALL

K1 = torch.tensor([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])


def fibonacci_sphere(n: int, radius: float) -> torch.Tensor:
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5**0.5) * i
    rho = (1 - z**2).sqrt()
    return (radius * torch.stack((rho * phi.cos(), rho * phi.sin(), z), -1)).float()


def box_surface(size: tuple[float, float, float], n: int, seed: int = 0) -> torch.Tensor:
    """``n`` points uniform on the surface of a centred box of side lengths ``size`` (metres)."""
    g = torch.Generator().manual_seed(seed)
    half = torch.tensor(size) / 2
    areas = torch.tensor([size[1] * size[2], size[0] * size[2], size[0] * size[1]])
    axis = torch.multinomial(areas.repeat_interleave(2), n, replacement=True, generator=g)
    p = (torch.rand(n, 3, generator=g) * 2 - 1) * half
    a, sign = axis // 2, (axis % 2) * 2 - 1
    p[torch.arange(n), a] = sign.float() * half[a]
    return p


def ray_box_front(R: torch.Tensor, t: torch.Tensor, size: tuple[float, float, float], uv: torch.Tensor) -> torch.Tensor:
    """Camera-frame ``(Q, 3)`` first hits of the pixels ``uv (Q, 2)``' rays on the box at (R, t);
    NaN where a ray misses (the slab method, in the box frame)."""
    d = torch.cat((uv, torch.ones_like(uv[:, :1])), 1) @ torch.linalg.inv(K1).T
    o_m, d_m = -(R.T @ t), d @ R  # the camera centre and the rays in the box frame
    half = torch.tensor(size) / 2
    with torch.no_grad():
        t1, t2 = (-half - o_m) / d_m, (half - o_m) / d_m
        near = torch.minimum(t1, t2).max(1).values
        far = torch.maximum(t1, t2).min(1).values
    s = torch.where(near < far, near, torch.full_like(near, float("nan")))
    return d * s[:, None]


def pixels_of(centre: torch.Tensor, half: float, step: float) -> torch.Tensor:
    g = torch.arange(-half, half + 1e-6, step)
    v, u = torch.meshgrid(g, g, indexing="ij")
    return torch.stack((u.reshape(-1), v.reshape(-1)), 1) + centre


def test_render_depth_is_the_nearest_surface_and_inf_where_it_sees_none():
    """A sphere's z-buffer at its projected centre is its front pole (the mean of its front
    layer, not the nearest point), off its silhouette and outside the grid nothing."""
    pts = fibonacci_sphere(4000, 0.05) + torch.tensor([0.0, 0.0, 0.6])
    c = project(torch.tensor([[[0.0, 0.0, 0.6]]]), K1[None])[0]
    r_px = 500 * 0.05 / 0.6
    q = torch.cat((c, c + torch.tensor([[0.0, 0.5 * r_px]]), c + torch.tensor([[1.6 * r_px, 0.0]]), c + torch.tensor([[500.0, 0.0]])))
    layer = torch.tensor([0.1 / 16])
    z = render_depth(pts[None], K1[None], c, torch.tensor([2 * r_px / 16]), 48, q[None], layer)[0]
    assert z[0].item() == pytest.approx(0.55, abs=5e-4)
    assert z[1].item() == pytest.approx(0.6 - 0.05 * math.sqrt(1 - 0.25), abs=1e-3)
    assert math.isinf(z[2]) and math.isinf(z[3])
    # the far hemisphere alone: its surface is what the centre sees then
    back = pts[pts[:, 2] > 0.6]
    z_back = render_depth(back[None], K1[None], c, torch.tensor([2 * r_px / 16]), 48, q[None, :1], layer)[0]
    assert z_back[0].item() > 0.6


@pytest.mark.parametrize("start", [1.05, 0.95])
def test_a_sphere_moved_along_its_ray_comes_back_to_the_surface_it_meets(start):
    """Observed points on a sphere's front (exact ray casting); the pose starts 5 % off along
    the ray: the refined centre is within 2 mm and on the same ray."""
    r, t_gt = 0.05, torch.tensor([0.04, -0.03, 0.6])
    c = project(t_gt[None, None], K1[None])[0, 0]
    uv = pixels_of(c, 0.9 * 500 * r / 0.6, 2.0)
    d = torch.cat((uv, torch.ones_like(uv[:, :1])), 1) @ torch.linalg.inv(K1).T  # rays with z = 1
    b, cc = (d @ t_gt), (d * d).sum(1)
    disc = b**2 - cc * (t_gt @ t_gt - r**2)
    s = (b - disc.clamp_min(0).sqrt()) / cc
    obs = (d * s[:, None])[disc > 0]
    R = axis_angle_to_matrix(torch.tensor([0.3, -1.1, 0.7]))
    t0 = t_gt * start
    t, ok = refine_depth_along_ray(R[None], t0[None], fibonacci_sphere(2000, r)[None], torch.tensor([2 * r]), K1[None], obs[None],
                                   torch.ones(1, obs.shape[0], dtype=torch.bool), 3, 16)
    assert ok.all()
    assert (t0 - t_gt).norm() > 0.025 and (t[0] - t_gt).norm() < 2e-3
    assert torch.linalg.cross(t[0], t0).norm() < 1e-6  # along the ray: the projection is kept


def test_the_refined_depth_follows_the_rotation_it_is_given():
    """A flat box (20 x 10 x 2 cm) seen face on or edge on has its visible surface 1 cm or 10 cm
    before its centre: from the same observed points, the right rotation gives the right depth,
    the wrong one is off by about the difference."""
    size = (0.2, 0.1, 0.02)
    pts = box_surface(size, 4000)
    R_face = axis_angle_to_matrix(torch.tensor([0.0, 0.0, 0.4]))  # its thin side along the optical axis
    R_edge = axis_angle_to_matrix(torch.tensor([0.0, math.pi / 2, 0.0]))  # its 20 cm side along it
    t_gt = torch.tensor([0.02, 0.01, 0.7])
    c = project(t_gt[None, None], K1[None])[0, 0]
    diameter = torch.tensor([math.sqrt(sum(s**2 for s in size))])
    for R_true, R_other in ((R_face, R_edge), (R_edge, R_face)):
        obs = ray_box_front(R_true, t_gt, size, pixels_of(c, 80.0, 2.0))
        obs = obs[~obs.isnan().any(1)]
        args = (pts[None], diameter, K1[None], obs[None], torch.ones(1, obs.shape[0], dtype=torch.bool), 4, 16)
        t_right, _ = refine_depth_along_ray(R_true[None], (t_gt * 1.04)[None], *args)
        t_wrong, _ = refine_depth_along_ray(R_other[None], (t_gt * 1.04)[None], *args)
        assert abs(t_right[0, 2] - t_gt[2]) < 2e-3
        assert abs(t_wrong[0, 2] - t_gt[2]) > 0.03


def test_too_few_observed_points_keep_the_pose_and_invalid_ones_are_ignored():
    r, t_gt = 0.05, torch.tensor([0.0, 0.0, 0.6])
    pts = fibonacci_sphere(2000, r)[None]
    R = torch.eye(3)[None]
    front = torch.tensor([[[0.0, 0.0, 0.55], [0.01, 0.0, 0.551], [0.0, 0.01, 0.551], [0.0, -0.01, 0.551]]])
    t, ok = refine_depth_along_ray(R, (t_gt * 1.05)[None], pts, torch.tensor([0.1]), K1[None], front, torch.ones(1, 4, dtype=torch.bool), 3, 16)
    assert not ok.any() and torch.equal(t, (t_gt * 1.05)[None])  # 4 < min_points
    five = torch.cat((front, torch.tensor([[[0.0, 0.0, 0.55]]]), torch.tensor([[[0.0, 0.0, 0.1]] * 3])), 1)  # + 3 far-off outliers, invalid
    valid = torch.tensor([[True] * 5 + [False] * 3])
    t, ok = refine_depth_along_ray(R, (t_gt * 1.05)[None], pts, torch.tensor([0.1]), K1[None], five, valid, 3, 16)
    assert ok.all() and abs(t[0, 2] - 0.6) < 3e-3
    with pytest.raises(ValueError, match="model.depth_refine"):
        refine_depth_along_ray(R, t_gt[None], pts, torch.tensor([0.1]), K1[None], five, valid, 0, 16)


def visible_gt_points(dm, batch: dict, size: int = 400):
    """``(targets, points, diameter, obs, valid)`` of the batch's GT instances: their
    ``pose_targets``, model points ``(N, 2000, 3)`` and diameters ``(N,)`` metres, and the
    camera-frame points ``obs (N, size, 3)`` from the GT depth on their visible pixels (at most
    ``size``, evenly spread; zero padding) with their validity ``valid (N, size)``."""
    targets = pose_targets(batch)
    table = ObjectTable(dm.objects, 2000)
    rows = table.index(targets.obj_id)
    obs, valid = [], []
    for n in range(targets.obj_id.shape[0]):
        b = int(batch["inst_image"][n])
        depth = batch["depth"][b, 0]
        m = (batch["seg"][b] == targets.obj_id[n]) & (depth > 0)
        v, u = torch.nonzero(m, as_tuple=True)
        pix = torch.stack((u.float() + 0.5, v.float() + 0.5, torch.ones_like(u, dtype=torch.float32)), 1)
        p = pix @ torch.linalg.inv(targets.K[n]).T * depth[v, u][:, None]
        p = p[torch.linspace(0, p.shape[0] - 1, min(size, p.shape[0])).long()]
        obs.append(torch.cat((p, torch.zeros(size - p.shape[0], 3))))
        valid.append(torch.arange(size) < p.shape[0])
    return targets, table.points[rows], table.diameter[rows], torch.stack(obs), torch.stack(valid)


def test_on_the_synth_views_gt_depth_brings_a_shifted_pose_back(dm, batch):
    """The real models and the rendered GT depth of each instance's visible pixels: a GT pose
    moved 5 % along its ray comes back to within 1.5 mm of the GT depth (median over the
    instances seen on 50 pixels or more; each within 3 mm); one seen on fewer than 5 stays (the
    data's ``min_visib_fract`` leaves no such sliver: instance 0 again, on 3 of its pixels)."""
    targets, points, diameter, obs, valid = visible_gt_points(dm, batch)
    seen = valid.sum(1) >= 50
    assert seen.sum() >= 4
    t0 = targets.t * 1.05
    t, ok = refine_depth_along_ray(targets.R, t0, points, diameter, targets.K, obs, valid, 3, 16)
    err0, err = (t0 - targets.t)[:, 2].abs(), (t - targets.t)[:, 2].abs()
    assert ok[seen].all() and (err0 > 0.02).all()
    assert err[seen].median() < 1.5e-3 and (err[seen] < 3e-3).all()
    few = valid[:1].clone()
    few[:, 3:] = False
    t_few, ok_few = refine_depth_along_ray(targets.R[:1], t0[:1], points[:1], diameter[:1], targets.K[:1], obs[:1], few, 3, 16)
    assert ok[0] and not ok_few.any() and torch.equal(t_few, t0[:1])


def estimates_without_and_with(dm, batch: dict, test_refine: str, **kw):
    """The estimates of one untrained DGECN (tiny DG-PnP, every RoI cell in the mask) on ``batch``
    without refinement and with ``test_refine``; each module loads the other's state dict first
    (the refinement's model points are not in it)."""

    def head():
        torch.manual_seed(0)
        return DGPnP(k=4, edge_dims=(8, 8), emb_dim=16, keypoint_dim=8, fc=(16,), translation="depth")

    every_cell = {**SMALL, "mask_threshold": 0.0}  # the untrained segmentation's masks are empty: take every RoI cell
    plain = DGECN(lambda objects: DGECNExtractor(objects, **every_cell), head(), dm.objects, **kw).eval()
    refined = DGECN(lambda objects: DGECNExtractor(objects, **every_cell), head(), dm.objects, test_refine=test_refine, **kw).eval()
    refined.load_state_dict(plain.state_dict())
    plain.load_state_dict(refined.state_dict())
    with torch.no_grad():
        return plain.estimate(batch), refined.estimate(batch)


def test_the_module_moves_poses_along_their_rays_and_names_a_wrong_option(dm, batch):
    """``model.test_refine=depth`` keeps each rotation and moves each translation along its ray;
    its model points are not in the state dict (a checkpoint of either setting loads in the other);
    a bad value and an extractor without depth are named."""
    torch.manual_seed(0)
    kw = dict(test_instances="gt", test_depth="gt", depth_refine={"iterations": 3, "cells_per_diameter": 16, "points": 2000})

    a, b = estimates_without_and_with(dm, batch, "depth", **kw)
    assert torch.equal(a.valid, b.valid) and a.valid.any()
    v = a.valid
    assert torch.allclose(a.R[v], b.R[v])
    assert (torch.linalg.cross(a.t[v], b.t[v]).norm(dim=1) < 1e-5 * a.t[v].norm(dim=1) ** 2).all()
    assert ((a.t[v] - b.t[v]).norm(dim=1) > 1e-4).any()
    with pytest.raises(ValueError, match="model.test_refine must be none, depth or icp, got 'ransac'"):
        DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects, test_refine="ransac")
    with pytest.raises(ValueError, match="model.test_refine=depth compares the model with the 3D points"):
        DGECN(lambda objects: DGECNExtractor(objects, **{**SMALL, "use_depth": False}), RansacEPnP(), dm.objects, test_refine="depth",
              depth_refine=kw["depth_refine"])
    with pytest.raises(ValueError, match="model.depth_refine needs exactly"):
        DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects, test_refine="depth", depth_refine={"iterations": 3})
