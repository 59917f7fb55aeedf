"""BOP 2019 errors (MSSD, MSPD) on hand-built cases, and the greedy per-threshold matching."""


import numpy as np
import pytest
import torch

from dgecn.geometry import axis_angle_to_matrix, symmetry_transforms
from dgecn.metrics.bop19 import match_counts, mspd, mspd_thresholds, mssd, mssd_thresholds, recall_at

D = torch.float64
K = torch.tensor([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]], dtype=D)[None]
EYE = torch.eye(3, dtype=D)[None]


def box(n=400, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 3, generator=g, dtype=D) - 0.5) * torch.tensor([0.1, 0.06, 0.04], dtype=D)


def no_sym():
    return torch.eye(3, dtype=D)[None], torch.zeros(1, 3, dtype=D)


def test_mssd_of_a_translation_is_its_length_and_of_a_rotation_the_farthest_point():
    pts = box()
    t = torch.tensor([[0.0, 0.0, 1.0]], dtype=D)
    v = torch.tensor([[0.003, -0.004, 0.0]], dtype=D)
    assert mssd(EYE, t + v, EYE, t, pts, *no_sym()).item() == pytest.approx(0.005, abs=1e-12)
    R = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, 0.3]], dtype=D))
    expect = (pts @ R[0].T - pts).norm(dim=-1).max().item()
    assert mssd(R, t, EYE, t, pts, *no_sym()).item() == pytest.approx(expect, rel=1e-12)


def test_a_symmetric_object_rotated_by_its_symmetry_has_zero_mssd_and_mspd():
    pts = box()
    sym_R, sym_t = symmetry_transforms([np.block([[np.diag([-1.0, -1.0, 1.0]), np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])], [])
    sym_R, sym_t = sym_R.to(D), sym_t.to(D)
    R_gt = axis_angle_to_matrix(torch.tensor([[0.2, -0.4, 0.1]], dtype=D))
    t = torch.tensor([[0.05, 0.02, 0.8]], dtype=D)
    R_est = R_gt @ torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=D))[None]  # 180 degrees about z
    assert mssd(R_est, t, R_gt, t, pts, sym_R, sym_t).item() < 1e-12
    assert mspd(R_est, t, R_gt, t, K, pts, sym_R, sym_t).item() < 1e-9
    assert mssd(R_est, t, R_gt, t, pts, *no_sym()).item() > 0.05  # without the symmetry it is wrong


def test_a_pure_image_plane_shift_of_d_pixels_has_mspd_d():
    flat = box()
    flat[:, 2] = 0.0  # a planar object facing the camera: every point at the same depth
    z, d = 0.8, 7.0
    t = torch.tensor([[0.0, 0.0, z]], dtype=D)
    shift = torch.tensor([[d * z / 600.0, 0.0, 0.0]], dtype=D)
    assert mspd(EYE, t + shift, EYE, t, K, flat, *no_sym()).item() == pytest.approx(d, rel=1e-10)


def test_thresholds_follow_bop19():
    assert np.allclose(mssd_thresholds(0.2), 0.2 * np.arange(1, 11) * 0.05)
    assert np.allclose(mspd_thresholds(640), np.arange(5, 51, 5)) and np.allclose(mspd_thresholds(320), np.arange(5, 51, 5) / 2)


def test_match_counts_is_greedy_in_score_order_per_threshold():
    # rows: estimates in decreasing score; columns: GT instances
    errors = np.array([[2.0, 1.0], [5.0, 0.5]])
    # at 3: the first estimate takes GT 1 (its smaller error); the second cannot take it and GT 0 is too far
    # at 6: the second estimate falls back on GT 0
    assert match_counts(errors, np.array([0.4, 3.0, 6.0])).tolist() == [0, 1, 2]
    assert match_counts(np.zeros((0, 2)), np.array([1.0])).tolist() == [0]  # no estimate: no match
    assert match_counts(np.array([[0.1], [0.2]]), np.array([1.0])).tolist() == [1]  # one GT matched once


def test_recall_at_counts_strictly_below_and_fails_non_finite():
    e = torch.tensor([0.5, 1.0, float("inf"), float("nan")], dtype=D)
    assert recall_at(e, np.array([1.0, 2.0])).tolist() == [0.25, 0.5]


def test_pose_metrics_report_average_recalls_per_object_and_pooled():
    from dgecn.metrics import PoseMetrics
    from dgecn.objects import ObjectModel

    objs = {1: ObjectModel(obj_id=1, points=box().float(), diameter=0.12), 2: ObjectModel(obj_id=2, points=box(seed=1).float(), diameter=0.12)}
    m = PoseMetrics(objs)
    t = torch.tensor([[0.0, 0.0, 0.8]] * 3, dtype=D)
    R = EYE.expand(3, 3, 3)
    # object 1: two exact estimates; object 2: one missing
    m.update(torch.tensor([1, 1, 2]), R, t, R, t, K.expand(3, 3, 3), torch.tensor([True, True, False]))
    out = m.compute()
    assert out["per_object"]["1"]["ar_mssd"] == 100.0 and out["per_object"]["1"]["ar_mspd"] == 100.0
    assert out["per_object"]["2"]["ar"] == 0.0
    assert out["mean"]["ar_mssd"] == pytest.approx(200 / 3) and out["mean"]["ar"] == pytest.approx(200 / 3)
