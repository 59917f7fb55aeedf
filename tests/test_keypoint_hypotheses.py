"""``dgecn.benchmarks.keypoint_hypotheses``: the head against PnP on its own hypotheses and the
best hypothesis per keypoint."""

import json
import math

import pytest
import torch

from dgecn.benchmarks.keypoint_hypotheses import (
    METHODS,
    TTA_METHODS,
    _keypoints_of,
    jitter_rois,
    jitter_spread,
    keypoint_aggregates,
    keypoint_errors,
    main,
    pool_hypotheses,
    reprojection_residual,
    solve_keypoints,
)
from dgecn.extractors.base import Correspondences
from dgecn.geometry import axis_angle_to_matrix, project, transform

from .test_dgecn import SMALL_OVERRIDES

NAN = float("nan")


def _untrained_checkpoint(overrides: list[str], path) -> str:
    """A checkpoint of the model ``overrides`` build, at its initialisation (as train.py writes one)."""
    from dgecn.benchmarks.common import build_model, compose_train

    torch.manual_seed(0)
    _, model = build_model(compose_train(["model=dgecn", *overrides]), "test")
    ckpt = {"state_dict": model.state_dict()}
    model.on_save_checkpoint(ckpt)
    torch.save(ckpt, path)
    return str(path)


def _clouds():
    """One instance, three keypoints of three hypotheses each: keypoint 0 has an invalid
    hypothesis of the highest weight, keypoint 1 weighs nothing, keypoint 2 has none valid."""
    x2d = torch.tensor([[[[10.0, 10.0], [12.0, 10.0], [50.0, 50.0]],
                         [[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]],
                         [[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]]])
    weight = torch.tensor([[[0.2, 0.6, 0.9], [0.0, 0.0, 0.0], [0.5, 0.5, 0.5]]])
    valid = torch.tensor([[[True, True, False], [True, True, True], [False, False, False]]])
    gt2d = torch.tensor([[[10.0, 11.0], [0.0, 3.0], [7.0, 7.0]]])
    return x2d, weight, valid, gt2d


def test_aggregates_read_only_valid_hypotheses():
    x2d, weight, valid, gt2d = _clouds()
    p = keypoint_aggregates(x2d, weight, valid, gt2d)
    assert set(p) == {"top1", "centroid", "oracle", "gt"} and torch.equal(p["gt"], gt2d)
    # keypoint 0: the invalid (50, 50) of weight 0.9 is never read
    assert p["top1"][0, 0].tolist() == [12.0, 10.0]
    assert p["centroid"][0, 0].tolist() == pytest.approx([(0.2 * 10 + 0.6 * 12) / 0.8, 10.0])
    assert p["oracle"][0, 0].tolist() == [10.0, 10.0]
    # keypoint 1: every weight 0 -> the plain mean; the nearest to (0, 3) is (0, 4)
    assert p["centroid"][0, 1].tolist() == pytest.approx([4 / 3, 4 / 3])
    assert p["oracle"][0, 1].tolist() == [0.0, 4.0]
    # keypoint 2: no valid hypothesis -> NaN
    for k in ("top1", "centroid", "oracle"):
        assert torch.isnan(p[k][0, 2]).all()


def test_errors_and_spread_in_pixels():
    x2d, weight, valid, gt2d = _clouds()
    p = keypoint_aggregates(x2d, weight, valid, gt2d)
    e = keypoint_errors(x2d, weight, valid, p)
    # oracle: keypoint 0 is 1 px off, keypoint 1 1 px off (keypoint 2 has none)
    assert e["oracle"].item() == pytest.approx(1.0)
    assert e["top1"].item() == pytest.approx((math.hypot(2, 1) + math.hypot(0, 3)) / 2)  # keypoint 1: the first of equal weights
    assert e["oracle"].item() <= e["centroid"].item() and e["oracle"].item() <= e["top1"].item()
    # the spread: keypoint 0's two valid points at 10 and 12 weighted 0.2 / 0.6 about 11.5:
    # sqrt((0.2 * 1.5^2 + 0.6 * 0.5^2) / 0.8); keypoint 1's three about (4/3, 4/3), equally
    s0 = math.sqrt((0.2 * 1.5**2 + 0.6 * 0.5**2) / 0.8)
    c = torch.tensor([4 / 3, 4 / 3])
    s1 = math.sqrt(sum(float((torch.tensor(q) - c).pow(2).sum()) for q in ([0.0, 0.0], [4.0, 0.0], [0.0, 4.0])) / 3)
    assert e["spread"].item() == pytest.approx((s0 + s1) / 2, rel=1e-5)
    none = keypoint_errors(x2d, weight, torch.zeros_like(valid), keypoint_aggregates(x2d, weight, torch.zeros_like(valid), gt2d))
    assert all(torch.isnan(v).all() for v in none.values())


def test_solve_keypoints_recovers_a_pose_and_needs_four_points(K64):
    torch.manual_seed(0)
    kp = (torch.rand(2, 9, 3, dtype=torch.float64) - 0.5) * 0.12  # a 12-cm object's keypoints
    R = axis_angle_to_matrix(torch.tensor([[0.3, -1.2, 0.5], [2.0, 0.4, -0.7]], dtype=torch.float64))
    t = torch.tensor([[0.02, -0.01, 0.6], [-0.03, 0.02, 0.8]], dtype=torch.float64)
    K = K64.to(torch.float64).expand(2, 3, 3)
    x2d = project(transform(kp, R, t), K)
    x2d[0, :5] = NAN  # instance 0: 4 keypoints left, enough
    est = solve_keypoints(kp, x2d, K)
    assert est.valid.all()
    assert torch.allclose(est.R, R, atol=1e-6) and torch.allclose(est.t, t, atol=1e-6)
    assert reprojection_residual(kp, x2d, est, K).tolist() == pytest.approx([0.0, 0.0], abs=1e-5)
    moved = x2d.clone()
    moved[1, 0, 0] += 9.0  # one keypoint of nine 9 px off: the pose absorbs part of it, the rest stays as residual
    res = reprojection_residual(kp, moved, solve_keypoints(kp, moved, K), K)
    assert 0.5 < res[1].item() < 3.0
    x2d[1, :6] = NAN  # 3 left: no pose
    est = solve_keypoints(kp, x2d, K)
    assert est.valid.tolist() == [True, False] and torch.equal(est.R[1], torch.eye(3, dtype=torch.float64))
    assert math.isnan(reprojection_residual(kp, x2d, est, K)[1].item())


def test_dense_hypotheses_are_refused():
    x3d = torch.rand(1, 2, 3, 3)  # each hypothesis its own 3D point: a dense extractor
    corr = Correspondences(x2d=torch.rand(1, 2, 3, 2), x3d=x3d, weight=torch.ones(1, 2, 3), valid=torch.ones(1, 2, 3, dtype=torch.bool),
                           K=torch.eye(3)[None], roi_center=torch.zeros(1, 2), roi_scale=torch.ones(1), obj_id=torch.ones(1, dtype=torch.long))
    with pytest.raises(ValueError, match="extractor=dgecn.extractors.GDRNetExtractor.*keypoint extractors"):
        _keypoints_of(corr, "dgecn.extractors.GDRNetExtractor")
    same = Correspondences(**{**corr.__dict__, "x3d": x3d[:, :, :1].expand(1, 2, 3, 3).contiguous()})
    assert torch.equal(_keypoints_of(same, "dgecn"), x3d[:, :, 0])


def test_jitter_rois_stays_within_its_amplitude():
    rois = {"roi_center": torch.tensor([[100.0, 80.0], [30.0, 40.0]]), "roi_scale": torch.tensor([60.0, 120.0]), "obj_id": torch.tensor([1, 5])}
    same = jitter_rois(rois, 0.0, torch.Generator().manual_seed(0))
    assert torch.equal(same["roi_center"], rois["roi_center"]) and torch.equal(same["roi_scale"], rois["roi_scale"])
    g = torch.Generator().manual_seed(0)
    draws = [jitter_rois(rois, 0.2, g) for _ in range(50)]
    shift = torch.stack([(d["roi_center"] - rois["roi_center"]) / rois["roi_scale"][:, None] for d in draws])
    ratio = torch.stack([d["roi_scale"] / rois["roi_scale"] for d in draws])
    assert shift.abs().max() <= 0.2 + 1e-6 and shift.abs().max() > 0.15  # the whole range is drawn
    assert ((ratio >= 0.8 - 1e-6) & (ratio <= 1.2 + 1e-6)).all() and ratio.std() > 0.05
    assert draws[0]["obj_id"] is rois["obj_id"]
    with pytest.raises(ValueError, match="--jitter-amp"):
        jitter_rois(rois, 1.0, g)


def test_pool_hypotheses_keeps_the_heaviest_valid_ones_with_their_points():
    """Two readings of one instance, two keypoints of two hypotheses: per keypoint the two
    heaviest valid ones of the four, each with its own 3D point and feature; the first reading's RoI."""
    def reading(x, w, v, centre):
        x2d = torch.tensor(x).reshape(1, 2, 2, 1).expand(1, 2, 2, 2).clone()
        return Correspondences(x2d=x2d, x3d=x2d.new_zeros(1, 2, 2, 3) + x2d[..., :1], weight=torch.tensor(w).reshape(1, 2, 2),
                               valid=torch.tensor(v).reshape(1, 2, 2), K=torch.eye(3)[None], roi_center=torch.tensor([centre]),
                               roi_scale=torch.tensor([50.0]), obj_id=torch.tensor([2]), feat=x2d[..., :1].expand(1, 2, 2, 6).clone())
    a = reading([1.0, 2.0, 3.0, 4.0], [0.1, 0.5, 0.9, 0.2], [True, True, True, True], [10.0, 10.0])
    b = reading([5.0, 6.0, 7.0, 8.0], [0.3, 0.99, 0.8, 0.4], [True, False, True, True], [12.0, 9.0])
    p = pool_hypotheses([a, b])
    assert p.x2d.shape == a.x2d.shape
    # keypoint 0: 0.5 (x 2) and 0.3 (x 5); b's 0.99 is invalid. keypoint 1: 0.9 (x 3) and 0.8 (x 7)
    assert p.x2d[0, 0, :, 0].tolist() == [2.0, 5.0] and p.x2d[0, 1, :, 0].tolist() == [3.0, 7.0]
    assert p.weight[0].flatten().tolist() == pytest.approx([0.5, 0.3, 0.9, 0.8]) and p.valid.all()
    assert torch.equal(p.x3d[..., 0], p.x2d[..., 0]) and torch.equal(p.feat[..., 3], p.x2d[..., 0])
    assert torch.equal(p.roi_center, a.roi_center)
    one = pool_hypotheses([a])  # one reading: its own hypotheses, heaviest first
    assert torch.equal(one.x2d.sort(2).values, a.x2d.sort(2).values) and (one.weight[..., :-1] >= one.weight[..., 1:]).all()


def test_jitter_spread_is_the_rms_over_the_readings():
    cents = torch.tensor([[[[0.0, 0.0], [1.0, 1.0]]], [[[2.0, 0.0], [1.0, 1.0]]]])  # (J=2, N=1, G=2, 2)
    assert jitter_spread(cents).tolist() == pytest.approx([(1.0 + 0.0) / 2])
    cents[1, 0, 1] = NAN  # a reading without the keypoint: the others' spread
    assert jitter_spread(cents).tolist() == pytest.approx([0.5])


def test_main_with_jitter_adds_the_averaged_readings(root, tmp_path):
    """At amplitude 0 every reading is the RoI itself: the averaged centroid is the centroid (its
    rotation scores the same), the readings' spread is 0; jittered, the readings differ."""
    overrides = [f"data.root={root}", *SMALL_OVERRIDES, "extractor.mask_threshold=0"]
    ckpt = _untrained_checkpoint(overrides, tmp_path / "untrained.ckpt")
    r = main(["--ckpt", ckpt, "--batches", "1", "--jitter", "2", "--jitter-amp", "0", *overrides])
    assert set(r["rotation"]) == set(METHODS) | set(TTA_METHODS) and r["jitter"] == {"readings": 2, "amp": 0.0}
    px = r["pixels"]["all"]
    assert px["jitter_spread"] == pytest.approx(0.0, abs=1e-4) and px["tta_centroid"] == pytest.approx(px["centroid"], rel=1e-5)
    assert r["rotation"]["tta_centroid"]["ad_0.1d_rot"] == pytest.approx(r["rotation"]["centroid"]["ad_0.1d_rot"])
    moved = main(["--ckpt", ckpt, "--batches", "1", "--jitter", "2", "--jitter-amp", "0.2", *overrides])
    assert moved["pixels"]["all"]["jitter_spread"] > 0.1
    with pytest.raises(SystemExit):
        main(["--ckpt", ckpt, "--jitter", "-1", *overrides])


def test_main_scores_every_method_on_the_split(root, tmp_path):
    """End to end on an untrained extractor: every GT instance scored by the five methods, the
    GT projections solved exactly, the oracle's keypoints never further than the top-1's."""
    overrides = [f"data.root={root}", *SMALL_OVERRIDES, "extractor.mask_threshold=0"]  # untrained: every cell of the RoI in its mask
    ckpt = _untrained_checkpoint(overrides, tmp_path / "untrained.ckpt")
    out = tmp_path / "kh.json"
    r = main(["--ckpt", ckpt, "--json", str(out), *overrides])
    assert json.loads(out.read_text())["instances"] == r["instances"] > 0 and r["without_hypotheses"] == 0
    assert set(r["rotation"]) == set(METHODS)
    gt = r["rotation"]["gt"]
    # float32 poses: arccos near 1 resolves ~0.02 deg, so "exact" is within 0.05 deg
    assert gt["ad_0.1d_rot"] == pytest.approx(100.0) and gt["re_median_deg"] < 0.05
    assert all(0.0 <= r["rotation"][m]["ad_0.1d_rot"] <= 100.0 for m in METHODS)
    px = r["pixels"]["all"]
    assert px["oracle"] <= px["top1"] and px["oracle"] <= px["centroid"] and px["spread"] > 0 and px["centroid_residual"] >= 0
    with pytest.raises(SystemExit):
        main(["--ckpt", ckpt, "--batches", "-1", *overrides])
    with pytest.raises(FileNotFoundError, match="--ckpt"):
        main(["--ckpt", str(tmp_path / "missing.ckpt"), *overrides])


@pytest.mark.parametrize("extractor", ["pvnet", "gdrnet"])
def test_main_takes_keypoint_extractors_and_refuses_dense_ones(root, tmp_path, extractor):
    """PVNet's voted hypotheses are keypoints (their GT projections solve exactly); GDR-Net's
    dense coordinates are not, and the error names the extractor."""
    overrides = [f"data.root={root}", "data.batch_size=2", f"extractor={extractor}"]
    args = ["--ckpt", _untrained_checkpoint(overrides, tmp_path / "untrained.ckpt"), "--batches", "1", *overrides]
    if extractor == "gdrnet":
        with pytest.raises(ValueError, match="GDRNetExtractor.*dense extractor"):
            main(args)
    else:
        r = main(args)
        assert r["instances"] > 0 and r["rotation"]["gt"]["ad_0.1d_rot"] == pytest.approx(100.0)
