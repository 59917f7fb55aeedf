import json
import math

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from scipy.spatial import cKDTree

from dgecn.geometry import axis_angle_to_matrix, symmetry_transforms
from dgecn.metrics import PointIndex, PoseMetrics, add, adi, auc_thresholds, auc_vocap, proj, proj_sym, rotation_error, summarize_pose_errors
from dgecn.metrics.bop19 import mspd
from dgecn.objects import ObjectModel

from .conftest import random_rotations


# --- independent numpy references written from the BOP toolkit definitions (pose_error.py)
def np_transform(pts, R, t):
    return pts @ R.T + t


def np_add(R_e, t_e, R_g, t_g, pts):
    return np.linalg.norm(np_transform(pts, R_e, t_e) - np_transform(pts, R_g, t_g), axis=1).mean()


def np_adi(R_e, t_e, R_g, t_g, pts):
    nn_dists, _ = cKDTree(np_transform(pts, R_e, t_e)).query(np_transform(pts, R_g, t_g), k=1)
    return nn_dists.mean()


def np_proj(R_e, t_e, R_g, t_g, K, pts):
    def p(x):
        uvw = x @ K.T
        return uvw[:, :2] / uvw[:, 2:]

    return np.linalg.norm(p(np_transform(pts, R_e, t_e)) - p(np_transform(pts, R_g, t_g)), axis=1).mean()


@pytest.fixture
def poses():
    g = torch.Generator().manual_seed(0)
    n = 6
    R_gt, R_pred = random_rotations(n, 1), random_rotations(n, 2)
    t_gt = torch.rand(n, 3, generator=g, dtype=torch.float64) * 0.2 + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    t_pred = t_gt + 0.01 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    pts = torch.rand(300, 3, generator=g, dtype=torch.float64) * 0.1 - 0.05
    return R_pred, t_pred, R_gt, t_gt, pts


def test_add_adi_proj_match_bop_definitions(poses, K64):
    R_pred, t_pred, R_gt, t_gt, pts = poses
    e_add, e_adi = add(*poses), adi(*poses)
    e_proj = proj(R_pred, t_pred, R_gt, t_gt, K64.expand(6, 3, 3), pts)
    for i in range(6):
        args = (R_pred[i].numpy(), t_pred[i].numpy(), R_gt[i].numpy(), t_gt[i].numpy())
        assert e_add[i].item() == pytest.approx(np_add(*args, pts.numpy()), rel=1e-10)
        assert e_adi[i].item() == pytest.approx(np_adi(*args, pts.numpy()), rel=1e-10)
        assert e_proj[i].item() == pytest.approx(np_proj(*args, K64.numpy(), pts.numpy()), rel=1e-10)
    assert (e_adi <= e_add + 1e-12).all()


def test_adi_chunking_gives_the_same_result(poses):
    full = adi(*poses)
    tiny_chunks = adi(*poses, max_elements=1000)
    assert torch.allclose(full, tiny_chunks)


def test_adi_kdtree_path_equals_the_brute_force_path():
    g = torch.Generator().manual_seed(5)
    n = 40
    R_gt, R_pred = random_rotations(n, 3), random_rotations(n, 4)
    t_gt = torch.rand(n, 3, generator=g, dtype=torch.float64) + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    t_pred = t_gt + 0.05 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    pts = torch.rand(2000, 3, generator=g, dtype=torch.float64) * 0.2 - 0.1
    brute = adi(R_pred, t_pred, R_gt, t_gt, pts)
    fast = adi(R_pred, t_pred, R_gt, t_gt, pts, index=PointIndex(pts))
    assert (fast - brute).abs().max() < 1e-9  # metres
    # and on near-exact poses, where nearest neighbours are ambiguous
    close = adi(R_gt, t_gt + 1e-6, R_gt, t_gt, pts, index=PointIndex(pts))
    assert (close - adi(R_gt, t_gt + 1e-6, R_gt, t_gt, pts)).abs().max() < 1e-9


def test_adi_is_zero_for_a_symmetric_pose():
    # points on a circle about z: rotating about z by the sampling step maps the set onto itself
    ang = torch.arange(36, dtype=torch.float64) * (2 * math.pi / 36)
    pts = torch.stack((0.05 * ang.cos(), 0.05 * ang.sin(), torch.zeros_like(ang)), -1)
    R_sym = axis_angle_to_matrix(torch.tensor([0, 0, 2 * math.pi / 36 * 5], dtype=torch.float64))[None]
    t = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64)[None]
    assert adi(R_sym, t, eye, t, pts).item() < 1e-12
    assert add(R_sym, t, eye, t, pts).item() > 0.03


def test_proj_sym_takes_the_minimum_over_symmetries(K64):
    pts = torch.tensor([[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0], [0.0, 0.02, 0.0], [0.0, -0.02, 0.0]], dtype=torch.float64)
    flip = axis_angle_to_matrix(torch.tensor([0, 0, math.pi], dtype=torch.float64))
    sym_R = torch.stack((torch.eye(3, dtype=torch.float64), flip))
    sym_t = torch.zeros(2, 3, dtype=torch.float64)
    t = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    R_pred = flip[None]
    eye = torch.eye(3, dtype=torch.float64)[None]
    assert proj(R_pred, t, eye, t, K64[None], pts).item() > 10
    assert proj_sym(R_pred, t, eye, t, K64[None], pts, sym_R, sym_t).item() < 1e-9


def test_auc_vocap_hand_computed():
    # d sorted = [0.01, 0.03, inf]; accuracy = [1/3, 2/3, 1]
    # mrec = [0, .01, .03, .1], mpre = [0, 1/3, 2/3, 2/3] -> (0.01/3 + 0.02*2/3 + 0.07*2/3) * 10
    e = torch.tensor([0.03, 0.2, 0.01])
    assert auc_vocap(e, 0.1) == pytest.approx((0.01 / 3 + 0.02 * 2 / 3 + 0.07 * 2 / 3) * 10)
    assert auc_vocap(torch.tensor([float("inf"), float("nan")])) == 0.0
    assert auc_vocap(torch.tensor([])) == 0.0
    assert auc_vocap(torch.zeros(10)) == pytest.approx(1.0)
    # errors spread uniformly over [0, 0.1] give about one half
    assert auc_vocap(torch.linspace(0, 0.1, 10001)) == pytest.approx(0.5, abs=1e-3)


def test_auc_thresholds_mean_recall():
    e = torch.tensor([0.005, 0.015, 0.5, float("inf")])
    th = torch.linspace(0.01, 0.1, 10)
    # recall at 0.01: 1/4; at 0.02..0.1: 2/4
    assert auc_thresholds(e, th) == pytest.approx((0.25 + 9 * 0.5) / 10)


def test_summarize_recalls_and_mean_over_objects():
    ids = torch.tensor([1, 1, 1, 1, 2, 2])
    ad = torch.tensor([0.001, 0.004, 0.009, float("inf"), 0.0, 0.5])
    out = summarize_pose_errors(ids, ad, ad, torch.tensor([1.0, 2.0, 6.0, 1.0, 0.0, 9.0]), {1: 0.1, 2: 1.0})
    o1 = out["per_object"]["1"]
    assert o1["ad_0.02d"] == pytest.approx(25.0)
    assert o1["ad_0.05d"] == pytest.approx(50.0)
    assert o1["ad_0.1d"] == pytest.approx(75.0)
    assert o1["rep_5px"] == pytest.approx(75.0)
    assert o1["n"] == 4
    assert out["mean"]["ad_0.1d"] == pytest.approx((75.0 + 50.0) / 2)
    assert out["mean"]["n"] == 6
    with pytest.raises(KeyError, match="object id 3"):
        summarize_pose_errors(torch.tensor([3]), ad[:1], ad[:1], ad[:1], {1: 0.1})


def make_objects() -> dict[int, ObjectModel]:
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(200, 3, generator=g, dtype=torch.float64) * 0.1 - 0.05
    ang = torch.arange(72, dtype=torch.float64) * (2 * math.pi / 72)
    ring = torch.stack((0.05 * ang.cos(), 0.05 * ang.sin(), torch.zeros_like(ang)), -1)
    sym_R, sym_t = symmetry_transforms(continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
    return {
        1: ObjectModel(1, pts, diameter=0.17, name="box"),
        2: ObjectModel(2, ring, diameter=0.1, symmetric=True, sym_R=sym_R, sym_t=sym_t, name="ring"),
    }


def test_pose_metrics_perfect_symmetric_and_missing(K64):
    m = PoseMetrics(make_objects())
    eye = torch.eye(3, dtype=torch.float64).expand(4, 3, 3)
    t = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(4, 3)
    R_ring = axis_angle_to_matrix(torch.tensor([0, 0, 0.7], dtype=torch.float64))
    R_pred = torch.stack((eye[0], eye[0], R_ring, R_ring))
    valid = torch.tensor([True, False, True, True])
    m.update(torch.tensor([1, 1, 2, 2]), R_pred, t, eye, t, K64.expand(4, 3, 3), valid)
    out = m.compute()
    assert out["per_object"]["1"]["ad_0.1d"] == pytest.approx(50.0)  # one perfect, one missing
    assert out["per_object"]["2"]["ad_0.1d"] == pytest.approx(100.0)  # ADD-S forgives the rotation
    assert out["per_object"]["2"]["rep_5px"] == pytest.approx(100.0)  # symmetric REP
    assert out["n_invalid"] == 1
    assert out["mean"]["n"] == 4
    with pytest.raises(KeyError, match="object id 7"):
        m.update(torch.tensor([7]), eye[:1], t[:1], eye[:1], t[:1], K64[None])


def test_rotation_error_is_the_angle_and_the_smallest_over_symmetries():
    axis = torch.nn.functional.normalize(torch.randn(20, 3, dtype=torch.float64), dim=-1)
    angle = torch.rand(20, dtype=torch.float64) * math.pi
    R_gt = random_rotations(20)
    R_pred = axis_angle_to_matrix(axis * angle[:, None]) @ R_gt
    assert torch.allclose(rotation_error(R_pred, R_gt), angle, atol=1e-6)
    flip = torch.eye(4, dtype=torch.float64)
    flip[:3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi], dtype=torch.float64))
    sym_R, _ = symmetry_transforms(flip[None])  # identity + 180 deg about z
    R_sym = R_gt @ sym_R[1]  # the equivalent pose: no error for the symmetric object ...
    assert torch.allclose(rotation_error(R_sym, R_gt, sym_R), torch.zeros(20, dtype=torch.float64), atol=1e-6)
    assert torch.allclose(rotation_error(R_sym, R_gt), torch.full((20,), math.pi, dtype=torch.float64), atol=1e-6)  # ... 180 deg without


def test_pose_metrics_median_rotation_and_translation_errors(K64):
    m = PoseMetrics(make_objects())
    R_gt = torch.eye(3, dtype=torch.float64).expand(4, 3, 3)
    t_gt = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(4, 3)
    R_pred = torch.stack([axis_angle_to_matrix(torch.tensor([a, 0.0, 0.0], dtype=torch.float64)) for a in (0.1, 0.3, 0.2, 0.0)])
    t_pred = t_gt + torch.tensor([[0.0, 0.0, 0.01], [0.03, 0.04, 0.0], [0.0, 0.0, -0.02], [0.0, 0.0, 0.0]], dtype=torch.float64)
    valid = torch.tensor([True, True, True, False])  # the missing one is left out of the medians
    m.update(torch.tensor([1, 1, 1, 2]), R_pred, t_pred, R_gt, t_gt, K64.expand(4, 3, 3), valid)
    out = m.compute()
    row = out["per_object"]["1"]
    assert row["re_median"] == pytest.approx(0.2) and row["te_median"] == pytest.approx(0.02) and row["tz_median"] == pytest.approx(0.01)
    assert math.isnan(out["per_object"]["2"]["re_median"])  # no estimate of object 2
    assert out["mean"]["te_median"] == pytest.approx(0.02)  # pooled over the instances with an estimate


def test_pose_metrics_score_the_rotation_and_the_translation_each_alone(K64):
    """``ad_0.1d_rot`` keeps the estimated R with the GT t, ``ad_0.1d_trans`` the estimated t
    with the GT R: a pose off in depth alone fails ADD but passes the rotation's recall, a
    pose off in rotation alone the reverse; a symmetric object's halves are scored with ADD-S."""
    m = PoseMetrics(make_objects())
    n = 5
    R_gt = torch.eye(3, dtype=torch.float64).expand(n, 3, 3)
    t_gt = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(n, 3)
    turned = axis_angle_to_matrix(torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))  # 57 deg: ADD ~ 0.05 m > 0.017
    R_pred = torch.stack((R_gt[0], turned, turned, turned, R_gt[0]))
    deep = torch.tensor([0.0, 0.0, 0.03], dtype=torch.float64)  # 30 mm in depth > 0.1 d of both objects
    t_pred = torch.stack((t_gt[0] + deep, t_gt[0], t_gt[0] + deep, t_gt[0], t_gt[0] + deep))
    ids = torch.tensor([1, 1, 1, 2, 2])
    m.update(ids, R_pred, t_pred, R_gt, t_gt, K64.expand(n, 3, 3))
    out = m.compute()
    box, ring = out["per_object"]["1"], out["per_object"]["2"]
    assert box["ad_0.1d"] == 0.0  # every box pose fails: in depth, in rotation, in both
    assert box["ad_0.1d_rot"] == pytest.approx(100 / 3) and box["ad_0.1d_trans"] == pytest.approx(100 / 3)
    # the ring (in z = 0, symmetric about z) tilted 57 deg about y: ADD-S fails it, the GT R passes
    assert ring["ad_0.1d_rot"] == pytest.approx(50.0)
    assert ring["ad_0.1d_trans"] == pytest.approx(50.0)  # the 30 mm fails, the GT t passes
    assert out["mean"]["ad_0.1d_rot"] == pytest.approx((100 / 3 + 50.0) / 2)
    # a missing estimate fails both
    m.reset()
    m.update(ids[:1], R_gt[:1], t_gt[:1], R_gt[:1], t_gt[:1], K64[None], torch.tensor([False]))
    row = m.compute()["per_object"]["1"]
    assert row["ad_0.1d_rot"] == 0.0 and row["ad_0.1d_trans"] == 0.0


def _ddp_worker(rank: int, world: int, init_file: str, out_file: str) -> None:
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    m = PoseMetrics(make_objects())
    data = torch.load(out_file + ".data")
    sl = slice(rank, None, world)
    m.update(data["ids"][sl], data["R"][sl], data["t"][sl], data["R_gt"][sl], data["t_gt"][sl], data["K"][sl], data["valid"][sl])
    out = m.compute()
    with open(f"{out_file}.{rank}", "w") as f:
        json.dump(out, f)
    dist.destroy_process_group()


def test_pose_metrics_sync_across_two_processes(tmp_path, K64):
    g = torch.Generator().manual_seed(5)
    n = 20
    data = {
        "ids": torch.tensor([1, 2] * (n // 2)),
        "R": random_rotations(n, 7),
        "t": torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) + 0.01 * torch.randn(n, 3, generator=g, dtype=torch.float64),
        "R_gt": torch.eye(3, dtype=torch.float64).expand(n, 3, 3).clone(),
        "t_gt": torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(n, 3).clone(),
        "K": K64.expand(n, 3, 3).clone(),
        "valid": torch.rand(n, generator=g) > 0.2,
    }
    data["R"][::3] = torch.eye(3, dtype=torch.float64)  # some correct rotations
    out_file = str(tmp_path / "out")
    torch.save(data, out_file + ".data")
    mp.spawn(_ddp_worker, args=(2, str(tmp_path / "init"), out_file), nprocs=2, join=True)
    single = PoseMetrics(make_objects())
    single.update(data["ids"], data["R"], data["t"], data["R_gt"], data["t_gt"], data["K"], data["valid"])
    expect = json.loads(json.dumps(single.compute()))
    for rank in range(2):
        got = json.loads((tmp_path / f"out.{rank}").read_text())
        assert got["mean"]["n"] == n
        assert got["per_object"] == expect["per_object"]
        assert got["add_mean"] == pytest.approx(expect["add_mean"])


def test_proj_sym_chunking_gives_the_same_result(K64):
    R_pred, R_gt = random_rotations(5, 11), random_rotations(5, 12)
    t = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(5, 3)
    pts = torch.rand(50, 3, dtype=torch.float64) * 0.1
    sym_R, sym_t = symmetry_transforms(continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}], max_continuous_step=0.2)
    full = proj_sym(R_pred, t, R_gt, t, K64.expand(5, 3, 3), pts, sym_R, sym_t)
    tiny = proj_sym(R_pred, t, R_gt, t, K64.expand(5, 3, 3), pts, sym_R, sym_t, max_elements=10)
    assert torch.allclose(full, tiny)
    plain = proj(R_pred, t, R_gt, t, K64.expand(5, 3, 3), pts)
    assert (full <= plain + 1e-12).all()


def test_proj_sym_and_mspd_equal_the_bop_loop_over_symmetries(K64):
    """The symmetric REP and MSPD (``K`` folded into the GT pose) against the numpy reference
    that projects the model under each symmetry in turn (BOP's pose_error.py loop)."""
    R_pred, R_gt = random_rotations(4, 21), random_rotations(4, 22)
    g = torch.Generator().manual_seed(3)
    t_gt = torch.tensor([0.02, -0.01, 0.8], dtype=torch.float64) + 0.05 * torch.rand(4, 3, generator=g, dtype=torch.float64)
    t_pred = t_gt + 0.01 * torch.randn(4, 3, generator=g, dtype=torch.float64)
    pts = torch.rand(200, 3, generator=g, dtype=torch.float64) * 0.1 - 0.05
    sym_R, _ = symmetry_transforms(continuous=[{"axis": [0, 0, 1], "offset": [0, 0, 0]}], max_continuous_step=0.5)
    sym_t = 0.01 * torch.randn(sym_R.shape[0], 3, generator=g, dtype=torch.float64)  # any transforms: the test is of the arithmetic
    K = K64.expand(4, 3, 3)
    rep, worst = proj_sym(R_pred, t_pred, R_gt, t_gt, K, pts, sym_R, sym_t), mspd(R_pred, t_pred, R_gt, t_gt, K, pts, sym_R, sym_t)

    def p(x):
        uvw = x @ K64.numpy().T
        return uvw[:, :2] / uvw[:, 2:]

    for b in range(4):
        P, Rg, tg, Rp, tp = pts.numpy(), R_gt[b].numpy(), t_gt[b].numpy(), R_pred[b].numpy(), t_pred[b].numpy()
        per_sym_mean, per_sym_max = [], []
        for S_R, S_t in zip(sym_R.numpy(), sym_t.numpy()):
            d = np.linalg.norm(p(np_transform(P, Rp, tp)) - p(np_transform(P, Rg @ S_R, Rg @ S_t + tg)), axis=1)
            per_sym_mean.append(d.mean())
            per_sym_max.append(d.max())
        assert rep[b].item() == pytest.approx(min(per_sym_mean), rel=1e-10)
        assert worst[b].item() == pytest.approx(min(per_sym_max), rel=1e-10)


def test_summary_line_shows_the_recalls_the_medians_and_each_half_alone():
    from dgecn.run import summary_line

    row = {"split": "test", "add_recall_0.1d": 12.5, "rep_recall_5px": 3.0, "add_mean": 0.0712, "re_median": math.radians(40.0),
           "te_median": 0.031, "tz_median": 0.029, "ad_0.1d_rot": 20.0, "ad_0.1d_trans": 35.5, "n": 8}
    line = summary_line({"per_condition": [row]})
    assert line.startswith("test split=test: ADD(-S)@0.1d 12.5 %, REP@5px 3.0 %, mean ADD 71.2 mm")
    assert "rotation 40.0 deg, translation 31.0 mm (depth 29.0 mm)" in line
    assert "rotation alone (GT t) 20.0 %, of the translation alone (GT R) 35.5 %" in line and line.endswith("(n=8)")
