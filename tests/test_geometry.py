import math

import pytest
import torch
from torch.autograd import gradcheck

from dgecn.geometry import (
    allocentric_to_egocentric,
    axis_angle_to_matrix,
    backproject,
    closest_symmetric_pose,
    crop_intrinsics,
    egocentric_to_allocentric,
    farthest_point_sampling,
    matrix_to_quaternion,
    matrix_to_rot6d,
    project,
    quaternion_to_matrix,
    rot6d_to_matrix,
    site_decode,
    site_encode,
    symmetry_transforms,
    transform,
    view_rotation,
)

from .conftest import random_rotations


def is_rotation(R: torch.Tensor, tol: float = 1e-6) -> bool:
    eye = torch.eye(3, dtype=R.dtype)
    return bool(((R.transpose(-1, -2) @ R - eye).abs().max() < tol) and ((torch.linalg.det(R) - 1).abs().max() < tol))


# ------------------------------------------------------------------ 6D rotations
def test_rot6d_round_trip():
    R = random_rotations(100)
    assert torch.allclose(rot6d_to_matrix(matrix_to_rot6d(R)), R, atol=1e-12)


def test_rot6d_gram_schmidt_keeps_first_column_direction():
    x = torch.randn(20, 6, dtype=torch.float64)
    R = rot6d_to_matrix(x)
    assert is_rotation(R)
    assert torch.allclose(R[..., :, 0], x[:, :3] / x[:, :3].norm(dim=-1, keepdim=True))
    # the second column lies in the plane of the two inputs
    n = torch.linalg.cross(x[:, :3], x[:, 3:], dim=-1)
    assert (torch.einsum("bi,bi->b", n, R[..., :, 1]).abs() < 1e-9).all()


def test_rot6d_batched_leading_dims():
    x = torch.randn(2, 3, 4, 6)
    assert rot6d_to_matrix(x).shape == (2, 3, 4, 3, 3)


@pytest.mark.parametrize("eps_dir", [1e-5, 0.0])
def test_rot6d_near_degenerate_inputs_give_rotations(eps_dir):
    a = torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64)
    x = torch.cat((a, 2.0 * a + eps_dir * torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)), dim=-1)
    R = rot6d_to_matrix(x)
    assert torch.isfinite(R).all() and is_rotation(R)
    zero_second = torch.cat((a, torch.zeros(1, 3, dtype=torch.float64)), -1)
    assert is_rotation(rot6d_to_matrix(zero_second))


def test_rot6d_gradcheck():
    x = torch.randn(4, 6, dtype=torch.float64, requires_grad=True)
    assert gradcheck(rot6d_to_matrix, (x,))


def test_rot6d_rejects_bad_shape():
    with pytest.raises(ValueError, match="x must have shape"):
        rot6d_to_matrix(torch.randn(3, 5))


# ------------------------------------------------------------------ quaternions
def test_quaternion_round_trip_and_sign():
    R = random_rotations(200, seed=1)
    q = matrix_to_quaternion(R)
    assert (q[:, 0] >= 0).all()
    assert torch.allclose(q.norm(dim=-1), torch.ones(200, dtype=torch.float64))
    assert torch.allclose(quaternion_to_matrix(q), R, atol=1e-12)


def test_quaternion_identity_and_180_degrees():
    assert torch.allclose(matrix_to_quaternion(torch.eye(3, dtype=torch.float64)), torch.tensor([1.0, 0, 0, 0], dtype=torch.float64))
    for axis in torch.eye(3, dtype=torch.float64):
        R = axis_angle_to_matrix(math.pi * axis)
        q = matrix_to_quaternion(R)
        assert torch.allclose(q, torch.cat((torch.zeros(1, dtype=torch.float64), axis)), atol=1e-12)
        assert torch.allclose(quaternion_to_matrix(q), R, atol=1e-12)
    # 180 degrees about an oblique axis
    axis = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    R = axis_angle_to_matrix(math.pi * axis / axis.norm())
    assert torch.allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-12)


def test_quaternion_gradcheck():
    q = torch.randn(5, 4, dtype=torch.float64, requires_grad=True)
    assert gradcheck(quaternion_to_matrix, (q,))
    R = random_rotations(5, seed=2).requires_grad_(True)
    assert gradcheck(matrix_to_quaternion, (R,))


def test_axis_angle_matches_rodrigues_and_zero():
    assert torch.allclose(axis_angle_to_matrix(torch.zeros(3, dtype=torch.float64)), torch.eye(3, dtype=torch.float64))
    Rz = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    assert torch.allclose(Rz @ torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0.0, 1, 0], dtype=torch.float64), atol=1e-12)


# ------------------------------------------------------------- allocentric
def test_view_rotation_maps_optical_axis_to_ray():
    t = torch.tensor([[0.3, -0.2, 1.0], [0.0, 0.0, 2.0], [-1.0, 2.0, 0.5]], dtype=torch.float64)
    Rv = view_rotation(t)
    assert is_rotation(Rv)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(Rv @ z, t / t.norm(dim=-1, keepdim=True))
    assert torch.allclose(Rv[1], torch.eye(3, dtype=torch.float64))  # on the axis: identity


def test_allocentric_round_trip_and_invariance():
    R = random_rotations(50, seed=3)
    t = torch.randn(50, 3, dtype=torch.float64) * 0.3 + torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    R_allo = egocentric_to_allocentric(R, t)
    assert torch.allclose(allocentric_to_egocentric(R_allo, t), R, atol=1e-12)
    # on the optical axis allocentric == egocentric
    t_axis = torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64)
    assert torch.allclose(egocentric_to_allocentric(R[:1], t_axis), R[:1])


def test_allocentric_gradcheck():
    R = random_rotations(3, seed=4).requires_grad_(True)
    t = torch.tensor([[0.2, 0.1, 1.0], [-0.5, 0.3, 2.0], [0.0, 0.0, 1.5]], dtype=torch.float64, requires_grad=True)
    assert gradcheck(allocentric_to_egocentric, (R, t))
    assert gradcheck(egocentric_to_allocentric, (R, t))


# ------------------------------------------------------------------ camera
def test_project_transform_known_values(K64):
    pts = torch.tensor([[0.0, 0.0, 2.0], [0.1, -0.2, 1.0]], dtype=torch.float64)
    uv = project(pts, K64)
    assert torch.allclose(uv, torch.tensor([[320.0, 240.0], [400.0, 80.0]], dtype=torch.float64))
    R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    out = transform(torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64), R, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    assert torch.allclose(out, torch.tensor([[0.0, 1.0, 1.0]], dtype=torch.float64), atol=1e-12)


def test_project_batched_and_gradcheck(K64):
    pts = torch.rand(2, 5, 3, dtype=torch.float64) + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    assert project(pts, K64.expand(2, 3, 3)).shape == (2, 5, 2)
    pts.requires_grad_(True)
    assert gradcheck(lambda p: project(p, K64), (pts,))


def test_project_points_behind_camera_are_mirrored_not_nan(K64):
    uv = project(torch.tensor([[0.1, 0.0, -1.0], [0.1, 0.0, 0.0]], dtype=torch.float64), K64)
    assert torch.isfinite(uv).all()
    assert uv[0, 0] < 320  # x > 0 behind the camera lands left of the centre


def test_backproject_inverts_project(K64):
    depth = torch.rand(1, 1, 6, 8, dtype=torch.float64) + 0.5
    depth[0, 0, 0, 0] = 0.0
    pts = backproject(depth, K64[None])
    assert pts.shape == (1, 3, 6, 8)
    assert torch.allclose(pts[0, 2], depth[0, 0])
    assert torch.equal(pts[0, :, 0, 0], torch.zeros(3, dtype=torch.float64))
    uv = project(pts[0].reshape(3, -1).T[1:], K64)
    v, u = torch.meshgrid(torch.arange(6.0), torch.arange(8.0), indexing="ij")
    assert torch.allclose(uv, torch.stack((u, v), -1).reshape(-1, 2)[1:].double(), atol=1e-9)
    with pytest.raises(ValueError, match="depth must have shape"):
        backproject(depth[0], K64[None])


def test_crop_intrinsics_moves_projections_with_the_crop(K64):
    box = torch.tensor([100.0, 50.0, 300.0, 250.0], dtype=torch.float64)
    Kc = crop_intrinsics(K64, box, (64, 64))
    pts = torch.tensor([[0.05, -0.02, 1.0], [-0.1, 0.1, 2.0]], dtype=torch.float64)
    uv, uvc = project(pts, K64), project(pts, Kc)
    scale = 64.0 / 200.0
    assert torch.allclose(uvc, (uv - box[:2]) * scale)
    with pytest.raises(ValueError, match="x2 > x1"):
        crop_intrinsics(K64, torch.tensor([10.0, 10.0, 5.0, 20.0], dtype=torch.float64), (64, 64))


# ------------------------------------------------------------------ SITE
def test_site_round_trip_and_scale_invariance(K64):
    t = torch.tensor([[0.1, -0.05, 0.8], [-0.2, 0.1, 1.6]], dtype=torch.float64)
    center = torch.tensor([[400.0, 180.0], [250.0, 300.0]], dtype=torch.float64)
    scale = torch.tensor([150.0, 75.0], dtype=torch.float64)
    s = site_encode(t, K64.expand(2, 3, 3), center, scale, 64)
    assert torch.allclose(site_decode(s, K64.expand(2, 3, 3), center, scale, 64), t, atol=1e-12)
    # the same object twice as far away with a RoI half as big keeps delta_z
    t2 = t[:1] * 2
    s2 = site_encode(t2, K64[None], center[:1], scale[:1] / 2, 64)
    assert torch.allclose(s2[:, 2], s[:1, 2])


def test_site_gradcheck(K64):
    site = torch.tensor([[0.1, -0.2, 1.5]], dtype=torch.float64, requires_grad=True)
    c = torch.tensor([[300.0, 200.0]], dtype=torch.float64)
    s = torch.tensor([120.0], dtype=torch.float64)
    assert gradcheck(lambda x: site_decode(x, K64[None], c, s, 64), (site,))
    with pytest.raises(ValueError, match="roi_scale must have shape"):
        site_encode(torch.ones(1, 3), K64[None], c, torch.ones(1, 1), 64)


# -------------------------------------------------------------------- FPS
def test_fps_selects_extremes_and_is_deterministic():
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(500, 3, generator=g)
    corners = torch.tensor([[-1.0, -1, -1], [1.0, 1, 1], [-1.0, 1, 1], [1.0, -1, -1]])
    pts = torch.cat((pts * 0.2 - 0.1, corners))
    kp = farthest_point_sampling(pts, 4)
    assert {tuple(p.tolist()) for p in kp} == {tuple(c.tolist()) for c in corners}
    assert torch.equal(kp, farthest_point_sampling(pts, 4))
    kp_first = farthest_point_sampling(pts, 3, start="first")
    assert torch.equal(kp_first[0], pts[0])
    with pytest.raises(ValueError, match="n must be in"):
        farthest_point_sampling(pts, 0)
    with pytest.raises(ValueError, match="start must be"):
        farthest_point_sampling(pts, 2, start="middle")


# --------------------------------------------------------------- symmetries
def test_symmetry_transforms_discrete_and_continuous():
    flip = torch.eye(4, dtype=torch.float64)
    flip[:3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi], dtype=torch.float64))
    R, t = symmetry_transforms(flip[None])
    assert R.shape == (2, 3, 3) and torch.allclose(R[0], torch.eye(3, dtype=torch.float64))
    R, t = symmetry_transforms(None, [{"axis": [0, 0, 1], "offset": [0.0, 0.01, 0.0]}], max_continuous_step=0.1)
    assert R.shape[0] == math.ceil(math.pi / 0.1)
    # every transform keeps points of the axis through `offset` in place
    p = torch.tensor([0.0, 0.01, 0.3], dtype=torch.float64)
    assert torch.allclose(R @ p + t, p.expand_as(t), atol=1e-12)


def _brick_symmetries() -> tuple[torch.Tensor, torch.Tensor]:
    flips = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    for i, axis in enumerate(torch.eye(3, dtype=torch.float64)):
        flips[i, :3, :3] = 2 * torch.outer(axis, axis) - torch.eye(3, dtype=torch.float64)  # 180 deg about the axis
        flips[i, :3, 3] = 0.01 * axis  # an offset, so that the translation part is exercised
    return symmetry_transforms(flips)


def test_closest_symmetric_pose_is_an_equivalent_pose_and_the_same_for_every_equivalent_input():
    sym_R, sym_t = _brick_symmetries()  # the identity and three 180-degree flips: a group
    sym_t = torch.zeros_like(sym_t)  # a group needs S_i s_j + s_i in the set: keep the rotations only
    R = random_rotations(50)
    t = torch.randn(50, 3, dtype=torch.float64) + torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    S, s = sym_R.expand(50, -1, -1, -1), sym_t.expand(50, -1, -1)
    R_c, t_c = closest_symmetric_pose(R, t, S, s)
    # one of the equivalent poses ...
    k = ((R[:, None] @ sym_R[None] - R_c[:, None]).abs().amax((-2, -1)) < 1e-9).float().argmax(1)
    assert torch.allclose(R_c, R @ sym_R[k], atol=1e-12) and torch.allclose(t_c, t, atol=1e-12)
    # ... the one closest to the camera frame ...
    trace = (R[:, None] @ sym_R[None]).diagonal(dim1=-2, dim2=-1).sum(-1)
    assert torch.allclose(R_c.diagonal(dim1=-2, dim2=-1).sum(-1), trace.amax(1))
    # ... and the same whichever equivalent pose was annotated
    for j in range(4):
        R_j, t_j = closest_symmetric_pose(R @ sym_R[j], t, S, s)
        assert torch.allclose(R_j, R_c, atol=1e-12) and torch.allclose(t_j, t_c, atol=1e-12)


def test_closest_symmetric_pose_moves_the_translation_with_the_symmetry_and_keeps_asymmetric_poses():
    sym_R, sym_t = _brick_symmetries()
    R, t = random_rotations(20), torch.randn(20, 3, dtype=torch.float64)
    R_c, t_c = closest_symmetric_pose(R, t, sym_R.expand(20, -1, -1, -1), sym_t.expand(20, -1, -1))
    pts = torch.randn(30, 3, dtype=torch.float64)
    # the canonical pose moves the symmetric copy of each point where the annotated pose moves the point
    k = ((R[:, None] @ sym_R[None] - R_c[:, None]).abs().amax((-2, -1)) < 1e-9).float().argmax(1)
    moved = transform(pts[None].expand(20, -1, -1), R_c, t_c)
    expected = transform(pts[None] @ sym_R[k].transpose(-1, -2) + sym_t[k][:, None], R, t)
    assert torch.allclose(moved, expected, atol=1e-12)
    eye_R, eye_t = torch.eye(3, dtype=torch.float64)[None, None].expand(20, 1, 3, 3), torch.zeros(20, 1, 3, dtype=torch.float64)
    R_a, t_a = closest_symmetric_pose(R, t, eye_R, eye_t)
    assert torch.equal(R_a, R) and torch.equal(t_a, t)
