"""The DGECN network: RoI crops, depth (L_d, DRN), segmentation -> instances, KFA, L_s, L_k,
the extractor's correspondences and the composite module."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from datamodules.bop import BOPDataModule
from datamodules.crops import crop_affine, crop_image
from dgecn.extractors import DGECNExtractor
from dgecn.geometry import crop_rois, roi_cell_to_image, roi_intrinsics
from dgecn.losses import (
    confidence_loss,
    focal_loss,
    heatmap_keypoints,
    heatmap_loss,
    heatmap_targets,
    keypoint_error_vs_centre,
    keypoint_loss,
    photometric_loss,
    ssim_dissimilarity,
    ssim_stats,
    supervised_depth_loss,
    unwarped_error,
)
from dgecn.modules import DGECN, match_instances, pose_targets
from dgecn.nets import KNNFeatureAggregation, drn_refine, instances_from_segmentation
from dgecn.nets.kfa import knn_indices
from dgecn.pnp import DGPnP, RansacEPnP


SMALL = dict(backbone={"depth": 18, "width": 0.25}, fpn_channels=16, roi_size=64, out_size=16, depth_channels=8, fuse_channels=16,
             kfa={"k": 4, "channels": 8, "hidden": 8}, depth={"min_depth": 0.2, "max_depth": 1.2}, num_hypotheses=16)


# ------------------------------------------------------------------ RoIs
def test_roi_crop_and_intrinsics_equal_the_datamodule_crop():
    rng = np.random.default_rng(0)
    img = rng.random((60, 80, 3)).astype(np.float32)
    c, s = np.array([41.3, 27.8]), 37.5
    A = crop_affine(c, s, 32)
    ref = crop_image(img, A, 32)
    center, side = torch.tensor([c], dtype=torch.float32), torch.tensor([s], dtype=torch.float32)
    got = crop_rois(torch.from_numpy(img.transpose(2, 0, 1))[None], torch.tensor([0]), center, side, 32)[0].numpy().transpose(1, 2, 0)
    assert np.abs(ref - got)[1:-1, 1:-1].max() < 1e-5  # the border differs only where the crop leaves the image
    K = np.array([[100.0, 0, 40], [0, 100, 30], [0, 0, 1]])
    assert np.allclose(roi_intrinsics(torch.tensor(K[None]), center.double(), side.double(), 32)[0].numpy(), A @ K)
    # a stride-4 map of the same image crops to the same place: on a linear ramp the 4x4 mean is
    # the value at the cell centre, so both crops agree exactly inside the image
    v, u = np.mgrid[0:60, 0:80].astype(np.float32)
    ramp = torch.from_numpy(0.01 * u + 0.02 * v)[None, None]
    fine = crop_rois(ramp, torch.tensor([0]), center, side, 32)
    coarse = crop_rois(torch.nn.functional.avg_pool2d(ramp, 4), torch.tensor([0]), center, side, 32, stride=4.0)
    assert (coarse - fine)[..., 4:-4, 4:-4].abs().max() < 1e-4
    # crop pixel u shows image point x1 + u side / out
    uv = torch.tensor([[[0.0, 0.0], [32.0, 16.0]]])
    assert torch.allclose(roi_cell_to_image(uv, center, side, 32), torch.tensor([[[c[0] - s / 2, c[1] - s / 2], [c[0] + s / 2, c[1]]]], dtype=torch.float32))


# ------------------------------------------------------------------ depth
def test_the_depth_loss_compares_the_neighbours_with_the_unaugmented_image(dm, batch):
    """An augmented training batch: L_d warps the (unaugmented) neighbours onto ``rgb_unaugmented``,
    not onto the jittered ``rgb`` the network sees, which matches them nowhere."""
    torch.manual_seed(0)
    ex = DGECNExtractor(dm.objects, **SMALL)
    out = ex(batch)
    gt = batch["depth"].clone()
    gt[gt == 0] = 2.0
    for k in ("a", "b"):  # both decoders at the GT depth: the warp then matches where the target is right
        out["image"][f"depth_{k}"] = gt
    jittered = batch["rgb"] * 0.6 + 0.3
    clean = ex.losses(out, batch)["loss_depth"]
    assert ex.losses(out, dict(batch, rgb=jittered, rgb_unaugmented=batch["rgb"]))["loss_depth"].item() == pytest.approx(clean.item(), rel=1e-6)
    assert ex.losses(out, dict(batch, rgb=jittered))["loss_depth"] > 1.2 * clean


def test_the_photometric_loss_prefers_the_true_depth(batch):
    """Warping the neighbour views with the GT depth explains the image better than any
    perturbed depth (scaled or noisy) on real synth views."""
    assert batch["neighbours_valid"].all()
    gt = batch["depth"].clone()
    gt[gt == 0] = 2.0  # no GT depth: far away
    args = (batch["K"], batch["neighbours_rgb"], batch["neighbours_T"], batch["neighbours_valid"])
    loss_gt = photometric_loss(batch["rgb"], gt, *args)
    torch.manual_seed(0)
    for wrong in (gt * 0.85, gt * 1.15, gt * torch.exp(0.1 * torch.randn_like(gt))):
        assert loss_gt < 0.5 * photometric_loss(batch["rgb"], wrong, *args)



def test_the_photometric_loss_with_its_shared_terms_is_the_same_loss(batch):
    """The target view's SSIM statistics and the unwarped error, computed once and handed to
    several depths' losses (as L_d does for its two decoders), give the same values and
    gradients bit for bit; a wrong ``ident`` shows that it is used."""
    gt = batch["depth"].clone()
    gt[gt == 0] = 2.0
    args = (batch["K"], batch["neighbours_rgb"], batch["neighbours_T"], batch["neighbours_valid"])
    rgb = batch["rgb"]
    stats = ssim_stats(rgb)
    ident = unwarped_error(rgb, batch["neighbours_rgb"], batch["neighbours_valid"], stats)
    assert ident.shape == gt.shape
    for depth in (gt, gt * 1.1):
        d1, d2 = depth.clone().requires_grad_(), depth.clone().requires_grad_()
        alone, shared = photometric_loss(rgb, d1, *args), photometric_loss(rgb, d2, *args, ident=ident, target_stats=stats)
        alone.backward()
        shared.backward()
        assert torch.equal(alone, shared) and torch.equal(d1.grad, d2.grad)
    assert torch.equal(ssim_dissimilarity(batch["neighbours_rgb"][:, 0], rgb, stats), ssim_dissimilarity(batch["neighbours_rgb"][:, 0], rgb))
    no_mask = torch.full_like(ident, float("inf"))  # every pixel counted: the mean over more pixels
    assert photometric_loss(rgb, gt, *args, ident=no_mask) != photometric_loss(rgb, gt, *args)

def test_drn_removes_replaces_or_keeps_the_uncertain_pixels():
    a = torch.tensor([1.0, 1.0, 2.0, 1.0]).view(1, 1, 2, 2)
    b = torch.tensor([1.02, 1.5, 2.0, 0.98]).view(1, 1, 2, 2)  # pixel 1 disagrees by ~40 %
    d, unc = drn_refine(a, b, tau=0.1, mode="remove")
    assert unc.flatten().tolist() == [False, True, False, False] and d.flatten()[1] == 0
    d, _ = drn_refine(a, b, tau=0.1, mode="mean")
    certain = torch.tensor([1.01, 2.0, 0.99])
    assert torch.allclose(d.flatten()[1], certain.mean())
    d, unc = drn_refine(a, b, tau=0.1, mode="off")
    assert not unc.any() and torch.allclose(d, (a + b) / 2)
    with pytest.raises(ValueError, match="remove|mean|off"):
        drn_refine(a, b, 0.1, "median")


# ------------------------------------------------------------- segmentation
def test_instances_from_segmentation_boxes_scores_and_nothing_found():
    prob = torch.zeros(2, 3, 8, 10)
    prob[:, 0] = 1.0
    prob[0, 0, 2:4, 3:7], prob[0, 2, 2:4, 3:7] = 0.1, 0.9  # class 2 at rows 2-3, cols 3-6
    prob[0, 0, 6, 0], prob[0, 2, 6, 0] = 0.2, 0.8  # a 1-cell speck of the same class: not the instance
    inst = instances_from_segmentation(prob, torch.tensor([5, 9]), stride=4.0, min_area=2, pad_scale=1.5)
    assert inst["obj_id"].tolist() == [9] and inst["image_index"].tolist() == [0]
    assert inst["bbox"][0].tolist() == [12.0, 8.0, 16.0, 8.0]  # cells 3..6 x 2..3 in pixels
    assert inst["roi_scale"][0].item() == pytest.approx(24.0) and inst["score"][0].item() == pytest.approx(0.9)
    empty = instances_from_segmentation(prob[1:], torch.tensor([5, 9]), stride=4.0)
    assert empty["obj_id"].numel() == 0 and empty["roi_center"].shape == (0, 2)


def test_focal_loss_is_cross_entropy_at_gamma_0_and_discounts_easy_pixels():
    torch.manual_seed(0)
    logits, target = torch.randn(2, 4, 5, 5), torch.randint(0, 4, (2, 5, 5))
    ce = torch.nn.functional.cross_entropy(logits, target)
    assert torch.allclose(focal_loss(logits, target, gamma=0.0), ce)
    easy = torch.zeros(1, 2, 1, 2)
    easy[0, 1, 0, 0], easy[0, 1, 0, 1] = 4.0, 0.0  # pixel 0 confidently right, pixel 1 unsure
    per = [focal_loss(easy[..., i:i + 1], torch.ones(1, 1, 1, dtype=torch.long), gamma=2.0).item() for i in range(2)]
    ce_per = [torch.nn.functional.cross_entropy(easy[..., i:i + 1], torch.ones(1, 1, 1, dtype=torch.long)).item() for i in range(2)]
    assert per[0] / ce_per[0] < 0.01 and per[1] / ce_per[1] == pytest.approx(0.25)
    ignore = torch.ones(2, 5, 5, dtype=torch.bool)
    ignore[0, 0, 0] = False
    assert torch.allclose(focal_loss(logits, target, 0.0, ignore), torch.nn.functional.cross_entropy(logits[:1, :, :1, :1], target[:1, :1, :1]))


def test_keypoint_loss_is_the_mean_hypothesis_distance_over_the_mask():
    kp = torch.zeros(1, 2, 2, 2, 2)
    kp[0, 0, 0, 0] = torch.tensor([3.0, 4.0])  # 5 from the GT (0, 0)
    mask = torch.tensor([[[True, False], [False, False]]])
    assert keypoint_loss(kp, torch.zeros(1, 2, 2), mask).item() == pytest.approx((5.0 + 0.0) / 2)


def test_confidence_loss_targets_exp_of_the_error_over_the_scale_in_the_mask():
    kp = torch.zeros(1, 1, 2, 2, 2)
    kp[0, 0, 0, 0] = torch.tensor([3.0, 4.0])  # 5 cells from the GT (0, 0); the cell (0, 1) is exact
    mask = torch.tensor([[[True, True], [False, False]]])
    conf = torch.full((1, 1, 2, 2), 0.5)
    for scale in (1.0, 4.0):
        want = (abs(0.5 - math.exp(-5.0 / scale)) + abs(0.5 - 1.0)) / 2
        assert confidence_loss(conf, kp, torch.zeros(1, 1, 2), mask, scale).item() == pytest.approx(want)
    # the target is detached: the confidence term does not move the offsets
    kp.requires_grad_(True)
    confidence_loss(conf.requires_grad_(True), kp, torch.zeros(1, 1, 2), mask, 4.0).backward()
    assert kp.grad is None or not kp.grad.any()


def test_the_confidence_scale_and_the_heatmap_are_dgecns_own_and_the_others_keep_their_originals():
    """``extractor.conf_scale``: DGECN's default target is exp(-error / 4 cells); SegDriven's
    config keeps the original's exp(-error), whatever DGECN's default is (the CPU tables' sizes
    keep it too: ``test_profiles_size_each_data_set``)."""
    from hydra import compose, initialize_config_dir

    conf = str(Path(__file__).resolve().parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        dgecn = compose("train", overrides=["paths.output_dir=unused"])
        segdriven = compose("train", overrides=["extractor=segdriven", "paths.output_dir=unused"])
        others = [compose("train", overrides=[f"extractor={e}", "paths.output_dir=unused"]) for e in ("pvnet", "gdrnet")]
    assert dgecn.extractor.conf_scale == 4.0 and segdriven.extractor.conf_scale == 1.0
    # DGECN's heatmap head and symmetric targets are its own: the other extractors keep their originals'
    assert (dgecn.extractor.keypoint_head, dgecn.extractor.symmetry_aware) == ("heatmap", True)
    for cfg in (segdriven, *others):
        assert (cfg.extractor.keypoint_head, cfg.extractor.symmetry_aware) == ("offset", False)


def test_keypoint_error_vs_centre_is_0_when_exact_and_1_for_the_pose_blind_answer():
    kp_gt = torch.tensor([[[3.0, 0.0], [0.0, 4.0], [1.0, 1.0]]])  # (1, G=3, 2), centre at (1, 1)
    centre = torch.tensor([[1.0, 1.0]])
    mask = torch.tensor([[[True, True], [False, True]]])
    exact = kp_gt[:, :, None, None].expand(1, 3, 2, 2, 2)
    blind = centre[:, None, None, None].expand(1, 3, 2, 2, 2)  # every keypoint at the centre
    assert keypoint_error_vs_centre(exact, kp_gt, centre, mask).item() == pytest.approx(0.0)
    assert keypoint_error_vs_centre(blind, kp_gt, centre, mask).item() == pytest.approx(1.0)
    assert keypoint_error_vs_centre(exact + torch.tensor([0.3, -0.4]), kp_gt, centre, mask).item() == pytest.approx(
        3 * 0.5 / (5 ** 0.5 + 10 ** 0.5 + 0.0))  # 0.5 off everywhere, over the baseline's distances
    assert keypoint_error_vs_centre(blind, kp_gt, centre, torch.zeros(1, 2, 2, dtype=torch.bool)).item() == 0.0


# -------------------------------------------------------------------- KFA
def test_heatmap_targets_are_a_gaussian_at_the_keypoints_cell_clamped_into_the_grid():
    kp = torch.tensor([[[2.0, 1.0], [40.0, -3.0]]])  # (1, G=2, 2): inside, and off the 8 x 8 grid
    t = heatmap_targets(kp, 8, 1.0)
    assert t.shape == (1, 2, 8, 8) and torch.allclose(t.flatten(2).sum(-1), torch.ones(1, 2))
    assert divmod(int(t[0, 0].argmax()), 8) == (1, 2)  # row v = 1, column u = 2
    assert divmod(int(t[0, 1].argmax()), 8) == (0, 7)  # the border cell nearest (40, -3)
    assert t[0, 0, 1, 3] / t[0, 0, 1, 2] == pytest.approx(math.exp(-0.5), rel=1e-5)  # one cell off at sigma 1
    wide = heatmap_targets(kp, 8, 2.0)
    assert wide[0, 0, 1, 2] < t[0, 0, 1, 2]


def test_heatmap_loss_is_0_at_the_target_and_grows_as_the_distribution_or_offsets_move():
    R = 8
    kp_gt = torch.tensor([[[2.3, 4.6]], [[5.0, 5.0]]])  # (n=2, G=1, 2)
    u = torch.arange(R, dtype=torch.float32)
    cells = torch.stack(torch.meshgrid(u, u, indexing="xy"), -1)  # (R, R, (u, v))
    exact = kp_gt[:, :, None, None].expand(2, 1, R, R, 2)
    logits = heatmap_targets(kp_gt, R, 1.5).log()
    kl, off = heatmap_loss(logits, exact, kp_gt, 1.5)
    assert kl.item() == pytest.approx(0.0, abs=1e-5) and off.item() == pytest.approx(0.0, abs=1e-6)
    shifted = heatmap_targets(kp_gt + 2.0, R, 1.5).log()
    assert heatmap_loss(shifted, exact, kp_gt, 1.5)[0] > 0.5
    # the cells' own centres as the keypoints: the offset term is the target-weighted distance
    kl_c, off_c = heatmap_loss(logits, cells.expand(2, 1, R, R, 2), kp_gt, 1.5)
    dist = (cells - kp_gt[:, :, None, None]).norm(dim=-1)  # (2, 1, R, R): each cell centre's distance to the keypoint
    want = (heatmap_targets(kp_gt, R, 1.5) * dist).flatten(1).sum(1).mean()  # per instance, then the mean over the two
    assert off_c.item() == pytest.approx(want.item(), rel=1e-5) and kl_c.item() == pytest.approx(0.0, abs=1e-5)
    # an instance of weight 0 is not counted; none counted: 0 with gradients
    bad = logits.clone()
    bad[1] = 0.0
    kl_w, _ = heatmap_loss(bad, exact, kp_gt, 1.5, weight=torch.tensor([1.0, 0.0]))
    assert kl_w.item() == pytest.approx(0.0, abs=1e-5)
    z = torch.zeros(2, 1, R, R, requires_grad=True)
    kl0, _ = heatmap_loss(z, exact, kp_gt, 1.5, weight=torch.zeros(2))
    kl0.backward()
    assert kl0.item() == 0.0 and z.grad is not None


def test_heatmap_keypoints_are_the_probability_weighted_cells_estimates():
    prob = torch.zeros(1, 1, 4, 4)
    prob[0, 0, 1, 2], prob[0, 0, 3, 0] = 0.75, 0.25
    kp = torch.zeros(1, 1, 4, 4, 2)
    kp[0, 0, 1, 2], kp[0, 0, 3, 0] = torch.tensor([2.2, 0.9]), torch.tensor([0.0, 3.0])
    assert torch.allclose(heatmap_keypoints(prob, kp), torch.tensor([[[0.75 * 2.2, 0.75 * 0.9 + 0.25 * 3.0]]]))


def test_kfa_depends_on_the_3d_neighbourhood_only():
    torch.manual_seed(0)
    kfa = KNNFeatureAggregation(k=4, channels=8, hidden=8).eval()
    pts = torch.rand(1, 3, 6, 6) * 0.1 + torch.tensor([0.0, 0.0, 0.6]).view(1, 3, 1, 1)
    valid = torch.ones(1, 6, 6, dtype=torch.bool)
    valid[0, 0, 0] = False
    f = kfa(pts, valid)
    assert f.shape == (1, 8, 6, 6) and f[0, :, 0, 0].abs().sum() == 0  # no depth: no local feature
    # a pixel without depth is nobody's neighbour: moving it changes nothing
    moved = pts.clone()
    moved[0, :, 0, 0] = pts[0, :, 1, 1] + 1e-4
    assert torch.allclose(kfa(moved, valid), f, atol=1e-6)
    # moving the whole cloud sideways (relative positions kept, same depths) changes nothing
    assert torch.allclose(kfa(pts + torch.tensor([0.03, -0.02, 0.0]).view(1, 3, 1, 1), valid), f, atol=1e-5)
    # but changing the local geometry does
    bent = pts.clone()
    bent[0, 2, 2:4, 2:4] += 0.05
    assert not torch.allclose(kfa(bent, valid)[0, :, 3, 3], f[0, :, 3, 3], atol=1e-4)


def _reference_knn_sets(points: torch.Tensor, valid: torch.Tensor, k: int) -> tuple[list[set], list[float]]:
    """Each valid pixel's k nearest valid pixels by float64 distances (a loop, for the test),
    and the gap (metres) between its k-th and (k+1)-th distances."""
    p = points[0].flatten(1).T.double()
    ok = valid[0].flatten()
    sets, gaps = [], []
    for i in range(p.shape[0]):
        if ok[i]:
            d = (p - p[i]).norm(dim=1).masked_fill(~ok, float("inf"))
            order = d.argsort()
            sets.append(set(order[:k].tolist()))
            gaps.append(float(d[order[k]] - d[order[k - 1]]))
    return sets, gaps


def test_windowed_neighbour_search_finds_the_exhaustive_neighbours():
    """The 7x7-window search with its bound gives every valid pixel the k nearest of the whole
    RoI: on a nearly flat patch (the window holds them), on a steep slope and beside a hole
    (where the bound sends pixels to the exhaustive search), and in a RoI with fewer valid
    pixels than k. Depths jittered so that no two distances tie in float64."""
    torch.manual_seed(0)
    R, k = 20, 8
    K = torch.tensor([[150.0, 0.0, 9.5], [0.0, 150.0, 9.5], [0.0, 0.0, 1.0]])[None]
    v, u = torch.meshgrid(torch.arange(R, dtype=torch.float32), torch.arange(R, dtype=torch.float32), indexing="ij")
    for z in (0.6 + 0.0005 * torch.rand(R, R),                 # nearly flat
              0.4 + 0.08 * u + 0.0005 * torch.rand(R, R)):     # steep: 8 cm of depth per cell
        pts = torch.stack(((u - 9.5) / 150.0 * z, (v - 9.5) / 150.0 * z, z))[None]
        valid = torch.ones(1, R, R, dtype=torch.bool)
        valid[0, 5:9, 3:12] = False  # a hole
        idx = knn_indices(pts, valid, k, K, window=3)
        assert idx.shape == (1, R * R, k)
        got = [set(idx[0, i].tolist()) for i in range(R * R) if valid[0].flatten()[i]]
        ref, gaps = _reference_knn_sets(pts, valid, k)
        assert got == ref
        # K=None, the exhaustive search (cdist): the same sets but where cdist's rounding can swap a near-tie
        full = [set(r.tolist()) for r in knn_indices(pts, valid, k)[0][valid[0].flatten()]]
        assert all(a == b for a, b, g in zip(full, ref, gaps) if g > 1e-4)
    few = torch.zeros(1, R, R, dtype=torch.bool)
    few[0, 2, 2:7] = True  # 5 valid pixels, k = 8: each has the 5 first, then pixels without depth (masked by callers)
    idx = knn_indices(pts, few, k, K, window=3)
    for i in few[0].flatten().nonzero()[:, 0].tolist():
        assert set(idx[0, i, :5].tolist()) == set(few[0].flatten().nonzero()[:, 0].tolist())
    with pytest.raises(ValueError, match="extractor.kfa.window"):
        KNNFeatureAggregation(window=0)


# ---------------------------------------------------------------- extractor
def test_extractor_correspondences_contract_and_gradients(dm, batch):
    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "mask_threshold": 0.1})
    with torch.no_grad():  # every object class at ~1/C > 0.1 everywhere: every RoI cell is an object cell
        ext.seg_head.net[-1].weight.zero_()
        ext.seg_head.net[-1].bias.copy_(torch.tensor([-5.0] + [5.0] * len(dm.objects)))
    out = ext(batch)
    corr = ext.correspondences(out, batch)
    n = batch["inst_image"].numel()
    assert corr.x2d.shape == (n, 9, 16, 2) and corr.feat.shape == (n, 9, 16, 6)
    assert corr.valid.any(-1).all()  # every keypoint of every instance has hypotheses ...
    rgb_sum = corr.feat[..., 3:].sum(-1)
    assert (rgb_sum[corr.valid] > 0).all()  # ... from cells inside the image (outside, the crop is 0)
    assert corr.maps.shape == (n, 27, 16, 16) and corr.mask.shape == (n, 16, 16)
    assert torch.equal(corr.x3d[:, :, 0], torch.stack([dm.objects[int(o)].keypoints[:9] for o in batch["inst"]["obj_id"]]))
    # hypotheses lie where the offsets put them, in image pixels, and carry their depth
    assert (corr.feat[..., 2] >= 0).all() and (corr.weight >= 0).all() and (corr.weight <= 1).all()
    corr.x2d.sum().backward(retain_graph=True)
    assert ext.corr_head[-1].weight.grad.abs().sum() > 0 and ext.backbone.conv1.weight.grad.abs().sum() > 0
    terms = ext.losses(out, batch)
    assert set(terms) == {"loss_depth", "loss_seg", "loss_kp", "loss_kp_dist", "kp_vs_centre"} and all(torch.isfinite(v) for v in terms.values())


def test_roi_features_align_resamples_the_image_features_with_one_backbone_pass(dm, batch):
    """``roi_features=align``: the RoIs' RGB features are the full image's FPN map on each RoI
    grid (no second backbone pass); ``crop`` runs the backbone on every RoI's crop."""
    torch.manual_seed(0)
    calls = {"n": 0}
    for mode, passes in (("crop", 2), ("align", 1)):
        ext = DGECNExtractor(dm.objects, **{**SMALL, "roi_features": mode})
        hook = ext.backbone.register_forward_hook(lambda *_: calls.__setitem__("n", calls["n"] + 1))
        calls["n"] = 0
        out = ext(batch)
        hook.remove()
        assert calls["n"] == passes
        corr = ext.correspondences(out, batch)
        assert corr.x2d.shape == (batch["inst_image"].numel(), 9, 16, 2)
    rois = out["rois"]
    seen = {}
    ext.fuse.register_forward_hook(lambda m, inp, o: seen.__setitem__("g_r", inp[0][:, : SMALL["fpn_channels"]]))
    out = ext(batch)
    expected = crop_rois(out["image"]["fpn"], rois["image_index"], rois["roi_center"], rois["roi_scale"], 16, stride=4.0)
    assert torch.allclose(seen["g_r"], expected)
    ext.correspondences(out, batch).x2d.sum().backward()
    assert ext.backbone.conv1.weight.grad.abs().sum() > 0  # L_k / L_p reach the backbone through the full image
    with pytest.raises(ValueError, match="roi_features must be crop|align"):
        DGECNExtractor(dm.objects, **{**SMALL, "roi_features": "pool"})


def test_roi_context_starts_as_the_papers_head_and_trains(dm, batch):
    """``extractor.roi_context=2``: with the weights of an extractor without the block, its
    outputs are that extractor's (the block starts as the identity); L_k reaches the block; a
    number of levels the grid cannot be halved by is an error naming the option."""
    torch.manual_seed(0)
    plain = DGECNExtractor(dm.objects, **SMALL).eval()
    ctx = DGECNExtractor(dm.objects, **{**SMALL, "roi_context": 2}).eval()
    missing, unexpected = ctx.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("roi_context.") for k in missing)
    with torch.no_grad():
        a, b = plain(batch)["roi"], ctx(batch)["roi"]
    assert torch.allclose(a["kp_cells"], b["kp_cells"]) and torch.allclose(a["conf"], b["conf"])
    ctx.train()
    out = ctx(batch)
    ctx.losses(out, batch)["loss_kp"].backward()
    assert all(p.grad is not None for p in ctx.roi_context.parameters())
    assert ctx.roi_context.up[-1][1].weight.grad.abs().sum() > 0  # the zero scale that opens the block learns
    with pytest.raises(ValueError, match="extractor.roi_context"):
        DGECNExtractor(dm.objects, **{**SMALL, "roi_context": 5})  # 16 cells cannot be halved 5 times


def test_xyz_aux_regresses_the_model_coordinates_beside_the_papers_keypoints(dm, batch):
    """``extractor.xyz_aux=true``: with a plain extractor's weights its keypoints and confidences
    are that extractor's (the head only adds a term); it asks the datamodule for the xyz maps;
    ``loss_xyz`` is the L1 of the normalised coordinates on the visible cells alone; it trains
    the head and the shared fused features, not the keypoint head; a batch without xyz maps is an
    error naming data.xyz_maps."""
    torch.manual_seed(0)
    plain = DGECNExtractor(dm.objects, **SMALL).eval()
    aux = DGECNExtractor(dm.objects, **{**SMALL, "xyz_aux": True}).eval()
    assert not plain.reads_xyz_targets and aux.reads_xyz_targets
    missing, unexpected = aux.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("xyz_head.") for k in missing)
    with torch.no_grad():
        a, b = plain(batch)["roi"], aux(batch)["roi"]
    assert torch.equal(a["kp_cells"], b["kp_cells"]) and torch.equal(a["conf"], b["conf"])
    assert b["xyz_norm"].shape == (batch["inst"]["obj_id"].shape[0], 3, 16, 16) and 0 < b["xyz_norm"].min() and b["xyz_norm"].max() < 1
    # the term's values: exact coordinates on the visible cells give 0 whatever lies outside them; +0.1 everywhere gives 0.1
    rois = aux.gt_rois(batch)
    from dgecn.extractors.dense_targets import pool_dense_targets
    from dgecn.losses import xyz_loss

    inst = batch["inst"]
    xyz_t, mask_t, _ = pool_dense_targets(inst["xyz"], inst["mask_visib"], inst["regions"], inst["has_mask"], 16, "test")
    assert mask_t.sum() > 20
    cls = aux.class_of[rois["obj_id"]] - 1
    exact = (xyz_t - aux.xyz_min[cls][..., None, None]) / aux.xyz_extent[cls][..., None, None]
    norm_t, cells = aux.xyz_targets(batch, rois)
    assert torch.equal(cells, mask_t) and torch.allclose(norm_t[mask_t[:, None].expand_as(norm_t)], exact[mask_t[:, None].expand_as(exact)])
    outside = torch.where(mask_t[:, None], exact, torch.full_like(exact, 7.0))
    assert xyz_loss(outside, norm_t, cells).item() == pytest.approx(0.0, abs=1e-7)
    assert xyz_loss(exact + 0.1, norm_t, cells).item() == pytest.approx(0.1, rel=1e-4)
    # what it trains
    aux.train()
    terms = aux.losses(aux(batch), batch)
    assert terms["loss_xyz"].item() > 0.05
    assert 0.5 < terms["xyz_vs_centre"].item() < 2 and not terms["xyz_vs_centre"].requires_grad  # an untrained head is no better than the centre
    diag = aux.keypoint_diagnostics(aux(batch), batch)  # the validation's view: the same terms without gradients
    assert set(diag) == {"loss_kp_dist", "kp_vs_centre", "loss_xyz", "xyz_vs_centre"} and not any(v.requires_grad for v in diag.values())
    terms["loss_xyz"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in aux.xyz_head.parameters() if p.dim() > 1)
    assert aux.fuse[0][0].weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in aux.corr_head.parameters())
    no_xyz = {**batch, "inst": {**inst, "xyz": torch.zeros_like(inst["xyz"])}}
    with pytest.raises(ValueError, match="data.xyz_maps"):
        aux.losses(aux(no_xyz), no_xyz)
    assert set(aux.keypoint_diagnostics(aux(no_xyz), no_xyz)) == {"loss_kp_dist", "kp_vs_centre"}  # a split without xyz maps: no xyz figures
    from dgecn.extractors import GDRNetExtractor, PVNetExtractor

    for other in (GDRNetExtractor, PVNetExtractor):  # their own forward_rois would never run the head
        with pytest.raises(ValueError, match="xyz_aux must be false"):
            other(dm.objects, **{**SMALL, "use_depth": False, "xyz_aux": True})


def test_xyz_error_vs_centre_is_1_for_the_boxs_centre_and_0_when_exact():
    """The pose-blind reference of the xyz head: the box's centre everywhere reads 1, exact
    coordinates 0, half-way between them 0.5; cells outside the mask do not count; no cell gives
    0, not a NaN."""
    from dgecn.losses import xyz_error_vs_centre

    g = torch.Generator().manual_seed(0)
    target = torch.rand(3, 3, 8, 8, generator=g)
    mask = torch.rand(3, 8, 8, generator=g) > 0.4
    centre = torch.full_like(target, 0.5)
    assert xyz_error_vs_centre(centre, target, mask).item() == pytest.approx(1.0, rel=1e-6)
    assert xyz_error_vs_centre(target, target, mask).item() == pytest.approx(0.0, abs=1e-7)
    assert xyz_error_vs_centre((target + centre) / 2, target, mask).item() == pytest.approx(0.5, rel=1e-5)
    wild_outside = torch.where(mask[:, None], target, torch.full_like(target, 9.0))
    assert xyz_error_vs_centre(wild_outside, target, mask).item() == pytest.approx(0.0, abs=1e-7)
    assert xyz_error_vs_centre(centre, target, torch.zeros_like(mask)).item() == 0.0


def test_the_module_weighs_the_xyz_term_by_its_lambda(dm, batch):
    torch.manual_seed(0)
    model = DGECN(lambda objects: DGECNExtractor(objects, **{**SMALL, "xyz_aux": True}), RansacEPnP(), dm.objects,
                  lambdas={"kp": 0.1, "xyz": 0.5})
    terms = model.training_losses(batch)
    expect = terms["loss_depth"] + terms["loss_seg"] + 0.1 * terms["loss_kp"] + 0.5 * terms["loss_xyz"]
    assert torch.allclose(terms["loss"], expect)
    assert model.reads_xyz_targets


def test_keypoint_diagnostics_are_the_training_terms_without_gradients(dm, batch):
    """val/kp_vs_centre and val/loss_kp_dist are the numbers the training logs, on the same
    outputs; a batch without masks gives none (not a 0 that reads as exact keypoints)."""
    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "use_depth": False}).eval()
    out = ext(batch)
    terms, diag = ext.losses(out, batch), ext.keypoint_diagnostics(out, batch)
    assert set(diag) == {"loss_kp_dist", "kp_vs_centre"} and not any(v.requires_grad for v in diag.values())
    for k in diag:
        assert diag[k].item() == pytest.approx(terms[k].item(), rel=1e-6)
    assert diag["kp_vs_centre"].item() > 0.5  # an untrained head is far from exact
    no_masks = {**batch, "has_seg": torch.zeros_like(batch["has_seg"])}
    assert ext.keypoint_diagnostics(out, no_masks) == {}


def test_extractor_without_depth_and_bad_options(dm, batch):
    ext = DGECNExtractor(dm.objects, **{**SMALL, "use_depth": False})
    assert ext.depth_net is None and ext.kfa is None
    out = ext(batch)
    assert "depth" not in out["image"] and "loss_depth" not in ext.losses(out, batch)
    assert (ext.correspondences(out, batch).feat[..., :3] == 0).all()
    with pytest.raises(ValueError, match="roi_size must be 4 x"):
        DGECNExtractor(dm.objects, **{**SMALL, "roi_size": 100})
    with pytest.raises(ValueError, match="fewer keypoints"):
        DGECNExtractor(dm.objects, **{**SMALL, "num_groups": 12})
    with pytest.raises(ValueError, match="photometric|supervised|both"):
        DGECNExtractor(dm.objects, **{**SMALL, "depth": {"loss": "lidar"}})


def test_extractor_learns_a_fixed_batch(dm, batch):
    """The cheapest learning check: segmentation and keypoint losses halve on one batch."""
    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "use_depth": False})
    opt = torch.optim.Adam(ext.parameters(), 3e-3)
    first = None
    for _ in range(40):
        terms = ext.losses(ext(batch), batch)
        loss = terms["loss_seg"] + 0.1 * terms["loss_kp"]
        first = first or {k: terms[k].item() for k in ("loss_seg", "loss_kp_dist")}
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert terms["loss_seg"].item() < 0.5 * first["loss_seg"]
    assert terms["loss_kp_dist"].item() < 0.5 * first["loss_kp_dist"]


# ---------------------------------------------------------------- module
def test_match_instances_takes_the_best_scored_prediction_of_the_object_and_image():
    rows = match_instances(torch.tensor([0, 0, 1, 1]), torch.tensor([3, 5, 3, 7]),
                           torch.tensor([0, 0, 1, 0]), torch.tensor([3, 3, 3, 5]), torch.tensor([0.2, 0.9, 0.5, 0.7]))
    assert rows.tolist() == [1, 3, 2, -1]


def test_dgecn_module_losses_and_an_image_with_nothing_found(dm, batch):
    torch.manual_seed(0)
    model = DGECN(lambda objects: DGECNExtractor(objects, **SMALL), DGPnP(k=4, edge_dims=(8, 8), emb_dim=16, keypoint_dim=8, fc=(16,)),
                  dm.objects, lambdas={"kp": 0.1}, pose_from_step=0)
    terms = model.training_losses(batch)
    assert {"loss_depth", "loss_seg", "loss_kp", "loss_pose", "loss"} <= set(terms)
    expect = terms["loss_depth"] + terms["loss_seg"] + 0.1 * terms["loss_kp"] + terms["loss_pose"]
    assert torch.allclose(terms["loss"], expect)
    model.eval()
    with torch.no_grad():  # a segmentation that sees only background: no instance, no crash, all failures
        model.extractor.seg_head.net[-1].bias.copy_(torch.tensor([50.0] + [-50.0] * len(dm.objects)))
        est = model.estimate(batch)
    assert est.R.shape[0] == pose_targets(batch).obj_id.shape[0] and not est.valid.any()
    # a non-differentiable head trains the extractor on its own losses
    ransac = DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects)
    assert ransac.lambdas["pose"] == 0.0 and "loss_pose" not in ransac.training_losses(batch)
    with pytest.raises(ValueError, match="unknown keys"):
        DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects, lambdas={"photo": 1.0})


@pytest.mark.parametrize("grad_x2d", [True, False])
def test_pose_grad_x2d_decides_whether_l_p_moves_the_keypoints(dm, batch, grad_x2d):
    """model.pose_grad_x2d=false hands the head detached 2D hypotheses: L_p no longer reaches the
    keypoint offsets, and still trains the network through the hypotheses' other inputs."""
    torch.manual_seed(0)
    model = DGECN(lambda objects: DGECNExtractor(objects, **SMALL), DGPnP(k=4, edge_dims=(8, 8), emb_dim=16, keypoint_dim=8, fc=(16,)),
                  dm.objects, lambdas={"depth": 0.0, "seg": 0.0, "kp": 0.0, "pose": 1.0}, pose_from_step=0, pose_grad_x2d=grad_x2d)
    seen = {}
    forward = model.head.forward

    def recording_forward(corr):
        seen["x2d"] = corr.x2d
        return forward(corr)

    model.head.forward = recording_forward
    terms = model.training_losses(batch)
    assert seen["x2d"].requires_grad == grad_x2d
    g_x2d = torch.autograd.grad(terms["loss"], seen["x2d"], allow_unused=True, retain_graph=True)[0] if grad_x2d else None
    assert (g_x2d is not None and g_x2d.abs().sum() > 0) == grad_x2d
    terms["loss"].backward()
    assert model.extractor.backbone.conv1.weight.grad.abs().sum() > 0  # L_p reaches the network either way


def test_inference_benchmark_counts_images_and_rois(root, tmp_path):
    from dgecn.benchmarks.inference import main

    out = tmp_path / "inf.json"
    r = main(["--batches", "1", "--pnp", "ransac_epnp", "--json", str(out), f"data.root={root}", "data.batch_size=2",
              "model.test_instances=gt", "extractor/backbone=resnet", "extractor.backbone.width=0.25", "extractor.roi_size=64", "extractor.out_size=16"])
    # 3 test images at batch 2: the warm-up batch holds 2, the timed one 1
    assert r["images"] == 1 and r["rois"] >= 1 and r["rois_per_s"] == pytest.approx(r["rois"] / r["seconds"])
    assert json.loads(out.read_text())["threads"] == torch.get_num_threads()


SMALL_OVERRIDES = ["data.batch_size=2", "extractor/backbone=resnet", "extractor.backbone.width=0.25", "extractor.roi_size=64", "extractor.out_size=16",
                   "extractor.fpn_channels=16", "extractor.fuse_channels=16", "extractor.depth_channels=8"]


def test_keypoint_ratios_pool_the_instances_and_leave_the_extractor_as_it_was(dm, batch):
    from dgecn.benchmarks.keypoint_generalisation import keypoint_ratios

    torch.manual_seed(0)
    ex = DGECNExtractor(dm.objects, **SMALL)
    ex.train()
    before = {k: v.clone() for k, v in ex.state_dict().items()}
    bs = keypoint_ratios(ex, [batch], batch_stats=True)  # BatchNorm on the batch's statistics, on a copy
    assert ex.training and all(torch.equal(before[k], v) for k, v in ex.state_dict().items())  # running stats untouched
    r, one = keypoint_ratios(ex, [batch, batch]), keypoint_ratios(ex, [batch])
    assert ex.training  # the mode it had
    ex.eval()
    with torch.no_grad():
        out = ex(batch)
        ref = keypoint_error_vs_centre(out["roi"]["kp_cells"], ex.gt_keypoint_cells(batch, out["roi"]),
                                       ex.gt_centre_cells(batch, out["roi"]), ex.gt_mask_cells(batch, out["rois"]))
    assert r["all"] == pytest.approx(ref.item(), rel=1e-5)  # the same batch twice: the ratio of one
    assert r["all"] == pytest.approx(one["all"]) and r["per_object"] == pytest.approx(one["per_object"])
    assert set(r["per_object"]) <= set(batch["inst"]["obj_id"].tolist()) and r["instances"] == 2 * one["instances"] > 0
    assert bs["all"] != pytest.approx(r["all"], rel=1e-6)  # an untrained network's BatchNorm: batch statistics differ


def test_keypoint_generalisation_benchmark_fits_a_fixed_batch(root, tmp_path):
    """On one fixed batch the head brings its keypoints closer (its targets, crops and head work),
    and the CSV holds one row per measurement. With the offset head, whose 30 steps the bounds
    were set for (the default heatmap memorises one batch slower: ``test_heatmap_head_learns_a_fixed_batch``)."""
    from dgecn.benchmarks.keypoint_generalisation import main

    out = tmp_path / "kp.csv"
    r = main(["--fixed-batch", "--steps", "30", "--every", "15", "--csv", str(out), f"data.root={root}", "data.augment=null",
              "model.optimizer.lr=3e-3", "extractor.keypoint_head=offset", "extractor.symmetry_aware=false", *SMALL_OVERRIDES])
    first, last = r["rows"]
    assert [first["step"], last["step"]] == [15, 30] and last["train_seconds"] > first["train_seconds"] > 0
    # measured with the batch's statistics: this early, BatchNorm's running averages still lag the weights
    assert last["train_batch_stats"] < 0.8 * first["train_batch_stats"] and last["train_step"] < first["train_step"]
    assert r["reference"]["pose_blind"] == 1.0 and 0 < last["val"] < 10
    lines = out.read_text().splitlines()
    assert lines[0].startswith("step,train_seconds,loss,train_step,train,train_batch_stats,val,val_batch_stats") and len(lines) == 3
    with pytest.raises(ValueError, match="per-cell keypoints"):
        main(["--steps", "1", f"data.root={root}", "extractor=pvnet", "data.batch_size=2"])
    with pytest.raises(SystemExit):
        main(["--terms", "photo", f"data.root={root}"])


def test_loss_balance_splits_the_gradient_by_term_and_part(dm, batch):
    """Each weighted term's gradient, part by part: the terms reach the parts they should, their
    sum is the loss's gradient, a lambda scales its term's norms and nothing else, and the
    cosine of two terms is that of their gradients over the parameters both reach."""
    from dgecn.benchmarks.loss_balance import part_of, summarise, term_gradients

    assert part_of("extractor.backbone._blocks.1._bn0.weight") == "extractor.backbone" and part_of("head.out.weight") == "head.out"
    torch.manual_seed(0)
    model = DGECN(lambda objects: DGECNExtractor(objects, **SMALL), DGPnP(k=4, edge_dims=(8, 8), emb_dim=16, keypoint_dim=8, fc=(16,)),
                  dm.objects, lambdas={"kp": 0.1}, pose_from_step=0)
    model.train()
    lam = dict(model.lambdas)
    r = term_gradients(model, batch, lam)
    norms = r["norms"]
    assert set(norms) == {"depth", "seg", "kp", "pose"}
    assert "extractor.seg_head" in norms["seg"] and "extractor.seg_head" not in norms["kp"] and "extractor.seg_head" not in norms["depth"]
    assert "extractor.depth_net" in norms["depth"] and "extractor.corr_head" not in norms["depth"] and "extractor.corr_head" in norms["kp"]
    assert not any(q.startswith("head.") for q in norms["kp"]) and "head.out" in norms["pose"]
    assert "extractor.backbone" in norms["seg"] and "extractor.backbone" in norms["kp"]
    assert {t for t in norms if "head.out" in norms[t]} == {"pose"}
    # the sum of the terms' gradients is the loss's: its norm from one backward of the whole loss
    model.zero_grad()
    model.training_losses(batch)["loss"].backward()
    whole = sum(float(q.grad.double().pow(2).sum()) for q in model.parameters() if q.grad is not None) ** 0.5
    assert r["loss_norm"] == pytest.approx(whole, rel=1e-4)
    # twice lambda_kp: twice its norms, the others as they were, the cosines unchanged
    r2 = term_gradients(model, batch, lam | {"kp": 0.2})
    for q, v in norms["kp"].items():
        assert r2["norms"]["kp"][q] == pytest.approx(2 * v, rel=1e-4)
    assert r2["norms"]["seg"] == pytest.approx(norms["seg"], rel=1e-4)
    assert r2["cosine"] == pytest.approx(r["cosine"], abs=1e-4)
    # the cosine over the shared parameters, recomputed from two separate backward passes
    grads = {}
    for t in ("seg", "kp"):
        model.zero_grad()
        terms = model.training_losses(batch)
        (lam[t] * terms[f"loss_{t}"]).backward()
        grads[t] = {n: q.grad.detach().clone() for n, q in model.named_parameters() if q.grad is not None and q.grad.any()}
    shared = sorted(set(grads["seg"]) & set(grads["kp"]))
    a = torch.cat([grads["seg"][n].flatten() for n in shared]).double()
    b = torch.cat([grads["kp"][n].flatten() for n in shared]).double()
    assert r["cosine"]["seg|kp"] == pytest.approx(float(a @ b / (a.norm() * b.norm())), abs=1e-4)
    # the summary: shares on the parts several terms reach sum to 1; clipping counted against the norm
    s = summarise([r, r2], clip=r["loss_norm"] * 1.0001)
    assert "extractor.backbone" in s["shares"] and "head.out" not in s["shares"]  # head.out: L_p's alone
    assert sum(s["shares"]["extractor.backbone"].values()) == pytest.approx(1.0)
    assert s["clipped"] == 0.5 and summarise([r], clip=None)["clipped"] is None  # r2's larger L_k weight pushes it over


def test_lr_scales_and_bn_eval(dm, batch):
    """model.lr_scales: each part's LR is the optimiser's times its factor (the longest matching name
    wins) and the warm-up schedule scales the groups alike; model.bn_eval: that part's BatchNorm
    normalises with its running statistics in training and does not update them; unknown parts are named."""
    from functools import partial

    from omegaconf import OmegaConf

    from dgecn.modules.schedules import warmup_cosine

    small = lambda objects: DGECNExtractor(objects, **SMALL)  # noqa: E731
    head = DGPnP(k=4, edge_dims=(8, 8), emb_dim=16, keypoint_dim=8, fc=(16,))
    model = DGECN(small, head, dm.objects, optimizer=partial(torch.optim.AdamW, lr=1e-3),
                  lr_scales={"extractor": 0.5, "extractor.backbone": 0.1}, bn_eval=["extractor.backbone"])
    opt = model.configure_optimizers()
    lr_of = {id(p): g["lr"] for g in opt.param_groups for p in g["params"]}
    assert lr_of[id(model.extractor.backbone.conv1.weight)] == pytest.approx(1e-4)
    assert lr_of[id(model.extractor.seg_head.net[-1].weight)] == pytest.approx(5e-4)
    assert lr_of[id(next(model.head.parameters()))] == pytest.approx(1e-3)
    assert len(lr_of) == sum(p.requires_grad for p in model.parameters()) and all("lr_scale" not in g for g in opt.param_groups)
    warmup_cosine(opt, total_steps=100, warmup=0.1)  # sets each group's LR for the first step
    assert sorted(g["lr"] for g in opt.param_groups) == pytest.approx([1e-5, 5e-5, 1e-4])  # step 1 of 10 of the warm-up, each group
    model.train()
    bn = model.extractor.backbone.bn1
    assert not bn.training and model.extractor.fpn.smooth[1].training and model.extractor.backbone.training
    before, fpn_before = bn.running_mean.clone(), model.extractor.fpn.smooth[1].running_mean.clone()
    model.extractor(batch)
    assert torch.equal(bn.running_mean, before)  # kept ...
    assert not torch.equal(model.extractor.fpn.smooth[1].running_mean, fpn_before)  # ... while the FPN's BatchNorm (training) moves
    with pytest.raises(ValueError, match="model.lr_scales: no part 'extractor.nope'"):
        DGECN(small, head, dm.objects, lr_scales={"extractor.nope": 0.1})
    with pytest.raises(ValueError, match="model.bn_eval: no part 'backbone'"):
        DGECN(small, head, dm.objects, bn_eval=["backbone"])
    with pytest.raises(ValueError, match="model.lr_scales: factors must be >= 0"):
        DGECN(small, head, dm.objects, lr_scales={"extractor": -1.0})
    with pytest.raises(ValueError, match="model.lr_scales.extractor.backbone: expected a number"):
        DGECN(small, head, dm.objects, lr_scales={"extractor": {"backbone": "slow"}})
    nested = DGECN(small, head, dm.objects, lr_scales=OmegaConf.create({"extractor": {"backbone": 0.1}}))  # as Hydra passes it
    assert nested.lr_scales == {"extractor.backbone": 0.1}


def test_a_lightning_fit_keeps_the_frozen_and_bn_eval_parts_in_eval_mode(dm, tmp_path):
    """Lightning does not call ``train()`` when a fit starts, and restores the modes it found after
    each validation: at every training step (after the sanity check and after a validation) the
    frozen part and the ``bn_eval`` part are in eval mode, and the backbone's BatchNorm
    statistics are the ones it started with."""
    from functools import partial

    import lightning as L

    small = lambda objects: DGECNExtractor(objects, **SMALL)  # noqa: E731
    head = DGPnP(k=4, edge_dims=(8, 8), emb_dim=16, keypoint_dim=8, fc=(16,))
    model = DGECN(small, head, dm.objects, optimizer=partial(torch.optim.AdamW, lr=1e-3), freeze=["extractor.depth_net"],
                  bn_eval=["extractor.backbone"])
    bn = model.extractor.backbone.bn1
    start = bn.running_mean.clone()
    seen = []

    class Modes(L.Callback):
        def on_train_batch_start(self, trainer, module, batch, batch_idx):
            ex = module.extractor
            seen.append((ex.training, ex.backbone.bn1.training, ex.backbone.layer1.training, ex.depth_net.training, ex.fpn.smooth[1].training))

    trainer = L.Trainer(max_epochs=2, limit_train_batches=2, limit_val_batches=1, num_sanity_val_steps=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, enable_checkpointing=False, accelerator="cpu",
                        callbacks=[Modes()], default_root_dir=tmp_path)
    trainer.fit(model, datamodule=dm)
    assert seen == [(True, False, True, False, True)] * 4
    assert torch.equal(bn.running_mean, start)


def test_init_from_stage_checkpoints_and_freeze(dm, batch, tmp_path):
    from dgecn.modules import PnPStage
    from dgecn.run import load_init_from

    small = lambda objects: DGECNExtractor(objects, **SMALL)  # noqa: E731
    head = lambda: DGPnP(k=4, edge_dims=(8, 8), emb_dim=16, keypoint_dim=8, fc=(16,))  # noqa: E731
    torch.manual_seed(0)
    stage = DGECN(small, head(), dm.objects)
    path = tmp_path / "stage.ckpt"
    torch.save({"state_dict": stage.state_dict()}, path)
    torch.manual_seed(1)
    model = DGECN(small, head(), dm.objects, init_from={"depth": str(path)}, freeze=["extractor.backbone", "extractor.depth_net"])
    load_init_from(model)
    ext, src = model.extractor, stage.extractor
    assert torch.equal(ext.backbone.conv1.weight, src.backbone.conv1.weight)
    assert torch.equal(ext.depth_net.decoder_b.out[1].weight, src.depth_net.decoder_b.out[1].weight)
    assert not torch.equal(ext.seg_head.net[-1].weight, src.seg_head.net[-1].weight)  # not part of "depth"
    # frozen: no gradients, and BatchNorm statistics kept in training mode
    assert not any(p.requires_grad for p in ext.backbone.parameters()) and any(p.requires_grad for p in ext.seg_head.parameters())
    model.train()
    assert not ext.backbone.training and ext.seg_head.training
    with pytest.raises(ValueError, match="model.freeze: no part 'extractor.nope'"):
        DGECN(small, head(), dm.objects, freeze=["extractor.nope"])
    bad = DGECN(small, head(), dm.objects, init_from={"head": str(tmp_path / "missing.ckpt")})
    with pytest.raises(FileNotFoundError, match=r"model.init_from.head=.*missing.ckpt: no such file"):
        load_init_from(bad)
    torch.save({"state_dict": {k: v for k, v in stage.state_dict().items() if not k.startswith("head.")}}, tmp_path / "nohead.ckpt")
    with pytest.raises(ValueError, match=r"model.init_from.head=.*nohead.ckpt: the checkpoint lacks"):
        model.init_parts({"head": torch.load(tmp_path / "nohead.ckpt")["state_dict"]}, {"head": str(tmp_path / "nohead.ckpt")})
    # a PnP stage on an extractor loaded frozen from a checkpoint
    pnp = PnPStage(head=head(), objects=dm.objects, extractor=small, init_from={"extractor": str(path)})
    load_init_from(pnp)
    assert torch.equal(pnp.extractor.corr_head[-1].weight, src.corr_head[-1].weight)
    assert pnp.trains and not any(p.requires_grad for p in pnp.extractor.parameters())
    corr = pnp.correspondences(batch)
    assert corr.num_groups == 9 and not corr.x2d.requires_grad
    # an extractor trained with roi_features=align has the same tensors but other meanings:
    # loading it into a crop config (and back) is an error naming the option, not a silent mismatch
    aligned = lambda objects: DGECNExtractor(objects, **{**SMALL, "roi_features": "align"})  # noqa: E731
    align_stage = DGECN(aligned, head(), dm.objects)
    assert align_stage.parts()["extractor.roi_features"] == "align" and stage.parts()["extractor.roi_features"] == "crop"
    torch.save({"state_dict": align_stage.state_dict(), "dgecn_parts": align_stage.parts()}, tmp_path / "align.ckpt")
    with pytest.raises(ValueError, match=r"init_from.extractor=.*align.ckpt: .*extractor.roi_features: checkpoint align vs config crop"):
        load_init_from(PnPStage(head=head(), objects=dm.objects, extractor=small, init_from={"extractor": str(tmp_path / "align.ckpt")}))
    load_init_from(PnPStage(head=head(), objects=dm.objects, extractor=aligned, init_from={"extractor": str(tmp_path / "align.ckpt")}))
    with pytest.raises(ValueError, match=r"extractor.roi_features: checkpoint crop vs config align"):
        align_stage.on_load_checkpoint({"dgecn_parts": stage.parts()})
    older = {k: v for k, v in stage.parts().items() if k != "extractor.roi_features"}  # written before the option was recorded: crop
    stage.on_load_checkpoint({"dgecn_parts": older})
    with pytest.raises(ValueError, match=r"extractor.roi_features: checkpoint crop vs config align"):
        align_stage.on_load_checkpoint({"dgecn_parts": older})


def test_test_depth_gt_puts_the_gt_depth_where_known_and_names_what_is_missing(dm, batch):
    from dgecn.modules.dgecn import with_gt_depth

    gt = batch["depth"]
    assert batch["has_depth"].all() and (gt > 0).any() and (gt == 0).any()  # the fixture has pixels without GT depth
    drn = torch.full_like(gt, 7.0)
    has = batch["has_depth"].clone()
    has[0] = False  # an image of the batch without GT depth keeps the DRN's everywhere
    out = with_gt_depth({"depth": drn, "seg_logits": torch.zeros(1)}, {**batch, "has_depth": has})
    known = (gt > 0) & has.view(-1, 1, 1, 1)
    assert torch.equal(out["depth"][known], gt[known]) and (out["depth"][~known] == 7.0).all()
    assert out["seg_logits"] is not None and torch.equal(drn, torch.full_like(gt, 7.0))  # the other outputs kept, the input untouched
    with pytest.raises(ValueError, match="this extractor has none"):
        with_gt_depth({"seg_logits": torch.zeros(1)}, batch)
    with pytest.raises(ValueError, match="needs GT depth in the evaluated split"):
        with_gt_depth({"depth": drn}, {k: v for k, v in batch.items() if k != "depth"})
    with pytest.raises(ValueError, match="model.test_depth must be pred or gt, got 'oracle'"):
        DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dm.objects, test_depth="oracle")


def test_experiment_depth_refit_trains_the_depth_decoders_alone(dm):
    """``experiment=depth_refit`` freezes every part but ``extractor.depth_net`` (the backbone
    too), trains L_d on the GT depth with the objects weighed up, and needs the trained run's
    checkpoint for both parts."""
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate
    from omegaconf import OmegaConf
    from omegaconf.errors import InterpolationToMissingValueError

    conf = str(Path(__file__).resolve().parents[1] / "conf")
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("train", overrides=["experiment=depth_refit", "refit_from=run.ckpt", "paths.output_dir=unused"])
        unset = compose("train", overrides=["experiment=depth_refit", "paths.output_dir=unused"])
    with pytest.raises(InterpolationToMissingValueError, match="Missing mandatory value: refit_from"):
        OmegaConf.to_container(unset.model.init_from, resolve=True, throw_on_missing=True)
    assert cfg.model.init_from.extractor == cfg.model.init_from.head == "run.ckpt" and cfg.extractor.depth.loss == "supervised"
    # the refits that ICP was measured on: two epochs, the objects' pixels weighed above the background's
    assert cfg.trainer.max_epochs == 2 and cfg.extractor.depth.object_weight > 1
    assert cfg.model.lambdas.depth > 0 and cfg.model.lambdas.seg == cfg.model.lambdas.kp == cfg.model.lambdas.pose == 0
    model = instantiate(cfg.model, _partial_=True)(objects=dm.objects)
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    depth_net = {n for n, _ in model.named_parameters() if n.startswith("extractor.depth_net.")}
    assert depth_net and trainable == depth_net
    model.train()
    assert model.extractor.depth_net.training and not model.extractor.backbone.training and not model.head.training


def test_the_photometric_loss_at_half_size_still_prefers_the_true_depth(dm, batch):
    ext = DGECNExtractor(dm.objects, **{**SMALL, "depth": {"min_depth": 0.2, "max_depth": 1.2, "photometric_scale": 0.5}})
    gt = batch["depth"].clone()
    gt[gt == 0] = 2.0

    def loss(f):
        d = gt * f
        return ext._depth_loss({"depth_a": d, "depth_b": d, "disp_a": 1 / d, "disp_b": 1 / d}, batch)

    assert loss(1.0) < 0.5 * min(loss(0.85), loss(1.15))
    with pytest.raises(ValueError, match="photometric_scale"):
        DGECNExtractor(dm.objects, **{**SMALL, "depth": {"photometric_scale": 0.0}})


def test_supervised_depth_loss_weights_the_pixels_with_gt_depth():
    """Mean |log d - log gt| over the pixels with GT depth in images that have it; a weight map
    makes it the weighted mean (log 2 on a pixel of weight 3, 0 on one of weight 1: 3/4 log 2)."""
    gt = torch.tensor([[1.0, 1.0], [0.0, 2.0]]).view(1, 1, 2, 2).repeat(2, 1, 1, 1)
    d = torch.tensor([[2.0, 1.0], [5.0, 2.0]]).view(1, 1, 2, 2).repeat(2, 1, 1, 1)
    has = torch.tensor([True, False])
    assert supervised_depth_loss(d, gt, has).item() == pytest.approx(np.log(2) / 3)  # pixel (1, 0) has no GT
    w = torch.tensor([[3.0, 1.0], [1.0, 0.0]]).view(1, 1, 2, 2).repeat(2, 1, 1, 1)
    assert supervised_depth_loss(d, gt, has, w).item() == pytest.approx(3 * np.log(2) / 4)
    assert supervised_depth_loss(d, gt, torch.tensor([False, False])).item() == 0


def test_depth_object_weight_counts_the_objects_pixels_more(dm, batch):
    """``extractor.depth.object_weight``: the same depth error costs more on the objects' visible
    pixels than on the background; at 1 they count alike, and an error on the background alone
    costs less when the objects weigh more."""
    gt = batch["depth"].clone()
    on_obj = (batch["seg"] > 0)[:, None] & (gt > 0)
    assert on_obj.any() and ((gt > 0) & ~on_obj).any()
    wrong_obj, wrong_bg = torch.where(on_obj, gt * 1.2, gt), torch.where(on_obj | (gt == 0), gt, gt * 1.2)
    wrong_obj[gt == 0], wrong_bg[gt == 0] = 1.0, 1.0

    def loss(weight, d):
        ext = DGECNExtractor(dm.objects, **{**SMALL, "depth": {"min_depth": 0.2, "max_depth": 1.2, "loss": "supervised", "object_weight": weight}})
        return ext._depth_loss({"depth_a": d, "depth_b": d, "disp_a": 1 / d, "disp_b": 1 / d}, batch).item()

    frac = on_obj.sum().item() / (gt > 0).sum().item()
    assert loss(1.0, wrong_obj) == pytest.approx(frac * np.log(1.2), rel=1e-4)
    assert loss(10.0, wrong_obj) == pytest.approx(10 * frac / (10 * frac + 1 - frac) * np.log(1.2), rel=1e-4)
    assert loss(10.0, wrong_bg) < loss(1.0, wrong_bg)
    with pytest.raises(ValueError, match="object_weight must be > 0"):
        DGECNExtractor(dm.objects, **{**SMALL, "depth": {"loss": "supervised", "object_weight": 0.0}})
    with pytest.raises(ValueError, match="loss=photometric has none"):  # it would be ignored
        DGECNExtractor(dm.objects, **{**SMALL, "depth": {"object_weight": 10.0}})


def test_perfect_keypoint_maps_give_the_gt_pose_through_the_whole_correspondence_path(dm, batch):
    """GT offsets in every cell of the GT mask -> Correspondences -> RANSAC-EPnP = the GT pose:
    the grid, RoI and intrinsics conventions of the extractor agree with the datamodule's."""
    from dgecn.geometry import project, transform

    ext = DGECNExtractor(dm.objects, **SMALL).eval()
    with torch.no_grad():
        out = ext(batch)
    roi, rois, inst = out["roi"], out["rois"], batch["inst"]
    n, R = rois["obj_id"].numel(), ext.out_size
    kp_gt = project(transform(ext.keypoints_of(rois["obj_id"]), inst["R"], inst["t"]), roi["K_out"])  # (n, G, 2) grid cells
    vis = (batch["seg"][rois["image_index"]] == rois["obj_id"].view(-1, 1, 1)).float()[:, None]
    mask = crop_rois(vis, torch.arange(n), rois["roi_center"], rois["roi_scale"], R, mode="nearest")[:, 0]
    roi["kp_cells"] = kp_gt[:, :, None, None].expand(n, 9, R, R, 2).clone()
    roi["conf"] = torch.ones(n, 9, R, R)
    roi["mask_prob"] = mask
    corr = ext.correspondences(out, batch)
    est = RansacEPnP()(corr)
    ok = mask.flatten(1).sum(1) >= 6
    assert ok.sum() >= 2 and est.valid[ok].all()
    assert torch.allclose(est.t[ok], inst["t"][ok], atol=1e-3)
    assert torch.allclose(est.R[ok], inst["R"][ok], atol=1e-3)


def test_heatmap_head_correspondences_losses_and_a_perfect_heatmap_give_the_gt_pose(dm, batch):
    """``keypoint_head=heatmap``: the hypotheses are each keypoint's likeliest cells anywhere in
    the RoI (an occluded keypoint's cell may be off the mask), weighed against the likeliest;
    a heatmap peaked at the GT keypoints' cells with exact offsets gives the GT pose through
    RANSAC-EPnP; off the predicted mask a hypothesis has no 3D point."""
    from dgecn.geometry import project, transform

    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "keypoint_head": "heatmap"})
    out = ext(batch)
    roi = out["roi"]
    n, R = batch["inst_image"].numel(), ext.out_size
    assert torch.allclose(roi["conf"].flatten(2).sum(-1), torch.ones(n, 9), atol=1e-5)
    terms = ext.losses(out, batch)
    assert set(terms) == {"loss_depth", "loss_seg", "loss_kp", "loss_kp_dist", "kp_vs_centre", "loss_kp_kl", "loss_kp_offset"}
    assert all(torch.isfinite(v) for v in terms.values()) and terms["loss_kp"].item() == pytest.approx((terms["loss_kp_kl"] + terms["loss_kp_offset"]).item())
    weighted = DGECNExtractor(dm.objects, **{**SMALL, "keypoint_head": "heatmap", "heatmap_weight": 10.0})
    weighted.load_state_dict(ext.state_dict())
    assert weighted.losses(weighted(batch), batch)["loss_kp"].item() == pytest.approx(10 * terms["loss_kp"].item(), rel=1e-4)
    terms["loss_kp"].backward(retain_graph=True)
    assert ext.corr_head[-1].weight.grad.abs().sum() > 0
    corr = ext.correspondences(out, batch)
    assert corr.x2d.shape == (n, 9, 16, 2) and corr.maps.shape == (n, 27, 16, 16)
    assert (corr.weight <= 1 + 1e-6).all() and torch.allclose(corr.weight.amax(-1), torch.ones(n, 9))
    assert ext.checkpoint_options()["extractor.keypoint_head"] == "heatmap"

    ext.eval()
    with torch.no_grad():
        out = ext(batch)
    roi, rois, inst = out["roi"], out["rois"], batch["inst"]
    kp_gt = project(transform(ext.keypoints_of(rois["obj_id"]), inst["R"], inst["t"]), roi["K_out"])  # (n, G, 2) grid cells
    vis = (batch["seg"][rois["image_index"]] == rois["obj_id"].view(-1, 1, 1)).float()[:, None]
    mask = crop_rois(vis, torch.arange(n), rois["roi_center"], rois["roi_scale"], R, mode="nearest")[:, 0]
    roi["kp_cells"] = kp_gt[:, :, None, None].expand(n, 9, R, R, 2).clone()
    roi["conf"] = heatmap_targets(kp_gt, R, 1.0)
    roi["mask_prob"] = mask
    corr = ext.correspondences(out, batch)
    seen = mask.flatten(1).any(1)
    assert torch.equal(corr.valid.all(-1).all(-1), seen) and not corr.valid[~seen].any()
    top = roi["conf"].flatten(2).topk(corr.num_hypotheses, dim=-1).indices  # (n, G, M) the cells the hypotheses came from
    outside = torch.gather(mask.flatten(1)[:, None].expand(n, 9, R * R), 2, top) < 0.5
    assert outside.any() and (~outside).any()
    assert (corr.feat[..., :3][outside] == 0).all() and (corr.feat[..., 2][~outside & seen.view(n, 1, 1)] > 0).any()
    est = RansacEPnP()(corr)
    inside = ((kp_gt >= 0) & (kp_gt <= R - 1)).all(-1).all(-1)
    ok = (mask.flatten(1).sum(1) >= 6) & inside
    assert ok.sum() >= 2 and est.valid[ok].all()
    assert torch.allclose(est.t[ok], inst["t"][ok], atol=1e-3)
    assert torch.allclose(est.R[ok], inst["R"][ok], atol=1e-3)


def test_heatmap_head_learns_a_fixed_batch(dm, batch):
    """The cheapest learning check of ``keypoint_head=heatmap``: the keypoints' distance halves
    on one batch, as the offsets' does (``test_extractor_learns_a_fixed_batch``)."""
    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "use_depth": False, "keypoint_head": "heatmap"})
    opt = torch.optim.Adam(ext.parameters(), 3e-3)
    first = None
    for _ in range(60):  # the offsets' test halves in 40: the heatmap starts nearer (its uniform start is the RoI's centre)
        terms = ext.losses(ext(batch), batch)
        first = first or terms["loss_kp_dist"].item()
        opt.zero_grad()
        (terms["loss_seg"] + terms["loss_kp"]).backward()
        opt.step()
    assert terms["loss_kp_dist"].item() < 0.5 * first


def test_keypoint_head_options_are_checked(dm):
    from dgecn.extractors import PVNetExtractor, SegDrivenExtractor

    objects = dm.objects
    with pytest.raises(ValueError, match="keypoint_head must be offset|heatmap"):
        DGECNExtractor(objects, **{**SMALL, "keypoint_head": "vectors"})
    with pytest.raises(ValueError, match="heatmap_sigma must be > 0"):
        DGECNExtractor(objects, **{**SMALL, "keypoint_head": "heatmap", "heatmap_sigma": 0.0})
    with pytest.raises(ValueError, match="heatmap_weight must be > 0"):
        DGECNExtractor(objects, **{**SMALL, "keypoint_head": "heatmap", "heatmap_weight": -1.0})
    for cls in (SegDrivenExtractor, PVNetExtractor):
        with pytest.raises(ValueError, match=f"{cls.__name__} keeps its original's representation"):
            cls(objects, **{**SMALL, "use_depth": False, "keypoint_head": "heatmap"})


def test_symmetric_keypoint_targets_do_not_depend_on_which_equivalent_pose_is_annotated(dm, batch):
    """symmetry_aware: a brick flipped 180 degrees or a cone turned about its axis looks the
    same, so its keypoint targets must be the same; asymmetric objects keep theirs."""
    inst = batch["inst"]
    n = inst["obj_id"].numel()
    roi = {"K_out": roi_intrinsics(batch["K"][batch["inst_image"]], inst["roi_center"], inst["roi_scale"], 16)}
    sym = torch.tensor([dm.objects[int(o)].sym_R.shape[0] > 1 for o in inst["obj_id"]])
    assert sym.any() and (~sym).any()
    R2, t2 = inst["R"].clone(), inst["t"].clone()
    for i in torch.nonzero(sym)[:, 0].tolist():  # annotate an equivalent pose instead
        obj = dm.objects[int(inst["obj_id"][i])]
        j = obj.sym_R.shape[0] // 2
        R2[i] = inst["R"][i] @ obj.sym_R[j].float()
        t2[i] = inst["R"][i] @ obj.sym_t[j].float() + inst["t"][i]
    flipped = {**batch, "inst": {**inst, "R": R2, "t": t2}}
    aware = DGECNExtractor(dm.objects, **{**SMALL, "symmetry_aware": True})
    plain = DGECNExtractor(dm.objects, **SMALL)  # the default: the annotated pose
    kp, kp_flipped = aware.gt_keypoint_cells(batch, roi), aware.gt_keypoint_cells(flipped, roi)
    assert kp.shape == (n, 9, 2)
    assert torch.allclose(kp, kp_flipped, atol=0.05)
    assert torch.equal(aware.gt_keypoint_cells(batch, roi)[~sym], plain.gt_keypoint_cells(batch, roi)[~sym])
    moved = (plain.gt_keypoint_cells(batch, roi) - plain.gt_keypoint_cells(flipped, roi))[sym, :-1].norm(dim=-1)
    assert moved.amax() > 1.0  # without it the surface keypoints' targets move (the centre does not)


def test_test_instances_from_a_bop_detections_file(root, dm, tmp_path):
    """Detections written from the GT visible boxes give the same RoIs, hence the same poses,
    as test_instances=gt; a detection of an object outside the dataset is dropped; a missing or
    malformed file is named."""
    from datamodules import bop_io

    dets = []
    for scene in sorted((root / "test").iterdir()):
        info = bop_io.load_scene_gt_info(scene / "scene_gt_info.json")
        gt = bop_io.load_scene_gt(scene / "scene_gt.json")
        for im_id, rows in info.items():
            for g, inf in zip(gt[im_id], rows):
                dets.append({"scene_id": int(scene.name), "image_id": im_id, "category_id": g["obj_id"], "score": 0.9,
                             "bbox": [float(v) for v in inf["bbox_visib"]], "time": -1})
            dets.append({"scene_id": int(scene.name), "image_id": im_id, "category_id": 77, "score": 1.0, "bbox": [1, 1, 5, 5], "time": -1})
    path = tmp_path / "dets.json"
    path.write_text(json.dumps(dets))
    dmf = BOPDataModule(root=str(root), batch_size=2, augment=None, detections=str(path))
    dmf.setup("test")
    b = next(iter(dmf.test_dataloader()))
    assert b["det_image"].shape == b["det_obj_id"].shape and b["det_obj_id"].numel() > 0
    assert 77 not in b["det_obj_id"].tolist()  # not an object of this dataset
    torch.manual_seed(0)
    make = lambda mode: DGECN(lambda objects: DGECNExtractor(objects, **SMALL), RansacEPnP(), dmf.objects, test_instances=mode).eval()  # noqa: E731
    torch.manual_seed(0)
    gt_model = make("gt")
    file_model = make("file")
    file_model.load_state_dict(gt_model.state_dict())
    with torch.no_grad():
        e_gt, e_file = gt_model.estimate(b), file_model.estimate(b)
    both = e_gt.valid & e_file.valid
    assert both.any() and torch.allclose(e_gt.t[both], e_file.t[both], atol=1e-4)
    with pytest.raises(ValueError, match="data.detections=PATH"):
        file_model.estimate(next(iter(dm.val_dataloader())))
    with pytest.raises(FileNotFoundError, match="data.detections=.*missing.json"):
        BOPDataModule(root=str(root), detections=str(tmp_path / "missing.json"))
    (tmp_path / "bad.json").write_text(json.dumps([{"scene_id": 0, "image_id": 0, "category_id": 1, "score": 1, "bbox": [0, 0, -3, 4]}]))
    with pytest.raises(bop_io.BOPFormatError, match=r"bad\.json.*w, h > 0"):
        BOPDataModule(root=str(root), detections=str(tmp_path / "bad.json"))


# ------------------------------------------------------------- RoI depth head
def test_roi_depth_refine_starts_from_the_drn_depth_and_reads_the_rois_scale(dm, batch):
    """``extractor.roi_depth=refine``: each cell's depth is the DRN's times ``exp(r)``; at the
    head's zero start that is the DRN's depth (its RoI median where the DRN removed the cell),
    and the hypotheses' 3D points are those depths back-projected on their cells."""
    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "roi_depth": "refine", "depth": {**SMALL["depth"], "tau": 0.02}})
    out = ext(batch)
    rois, z = out["rois"], out["roi"]["roi_depth"]
    d = crop_rois(out["image"]["depth"], rois["image_index"], rois["roi_center"], rois["roi_scale"], 16, mode="nearest")
    kept = d > 0
    assert kept.any() and (~kept).any()  # the DRN removed some cells at this tau
    assert torch.allclose(z[kept], d[kept])
    zmed = torch.stack([di[k].median() for di, k in zip(d, kept)])
    assert torch.allclose(z, torch.where(kept, z, zmed.view(-1, 1, 1, 1)))
    assert torch.allclose(out["roi"]["points"][:, 2:3], z, rtol=1e-5)
    corr = ext.correspondences(out, batch)
    assert (corr.feat[..., 2][corr.valid] > 0).all()  # no cell is unknown any more
    # the scale the head reads: the depth at which the diameter spans the RoI
    f = batch["K"][rois["image_index"]][:, 0, 0]  # fx = fy on synth
    diam = torch.tensor([dm.objects[int(o)].diameter for o in rois["obj_id"]])
    assert torch.allclose(ext.scale_depth(rois, out["roi"]["K_out"]), diam * f / rois["roi_scale"], rtol=1e-5)


def test_roi_depth_loss_is_the_log_error_on_the_objects_visible_cells_and_trains_the_head(dm, batch):
    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "roi_depth": "refine"})
    out = ext(batch)
    terms = ext.losses(out, batch)
    rois = out["rois"]
    gt = crop_rois(batch["depth"], rois["image_index"], rois["roi_center"], rois["roi_scale"], 16, mode="nearest")[:, 0]
    m = ext.gt_mask_cells(batch, rois) & (gt > 0)
    assert m.sum() > 20
    by_hand = (out["roi"]["roi_depth"][:, 0][m].log() - gt[m].log()).abs().mean()
    assert terms["loss_roi_depth"].item() == pytest.approx(by_hand.item(), rel=1e-5)
    ext.zero_grad()
    terms["loss_roi_depth"].backward()
    assert ext.roi_depth_head[-1].bias.grad.abs().sum() > 0
    assert ext.depth_net.decoder_a.out[1].weight.grad is None  # the DRN is trained by L_d alone
    # the per-object log-correction that is right on the median cell lowers it
    with torch.no_grad():
        ratio = (gt / out["roi"]["roi_depth"][:, 0]).log()
        for o in rois["obj_id"].unique():
            sel = (rois["obj_id"] == o)[:, None, None] & m
            ext.roi_depth_head[-1].bias[int(ext.class_of[o]) - 1] = ratio[sel].median().clamp(-1, 1)
        better = ext.losses(ext(batch), batch)["loss_roi_depth"]
    assert better.item() < 0.8 * terms["loss_roi_depth"].item()


def test_roi_depth_refine_reads_the_gt_depth_under_test_depth_gt_and_its_errors(dm, batch):
    from dgecn.extractors import SegDrivenExtractor
    from dgecn.modules.dgecn import with_gt_depth

    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "roi_depth": "refine"}).eval()
    with torch.no_grad():
        ext.roi_depth_head[-1].bias.fill_(0.5)  # a refinement that moves every cell
        img = with_gt_depth(ext.forward_image(batch), batch)
        rois = ext.gt_rois(batch)
        roi = ext.forward_rois(batch, img, rois)
    gt = crop_rois(batch["depth"], rois["image_index"], rois["roi_center"], rois["roi_scale"], 16, mode="nearest")
    known = gt > 0
    assert known.any() and (~known).any()
    assert torch.allclose(roi["points"][:, 2:3][known], gt[known], rtol=1e-5)
    assert torch.allclose(roi["points"][:, 2:3][~known], roi["roi_depth"][~known], rtol=1e-5)
    with pytest.raises(ValueError, match="extractor.roi_depth must be drn\\|refine, got 'lidar'"):
        DGECNExtractor(dm.objects, **{**SMALL, "roi_depth": "lidar"})
    with pytest.raises(ValueError, match="roi_depth=refine refines the depth network's depth"):
        DGECNExtractor(dm.objects, **{**SMALL, "roi_depth": "refine", "use_depth": False})
    with pytest.raises(ValueError, match="SegDrivenExtractor has no depth"):
        SegDrivenExtractor(dm.objects, **{**SMALL, "roi_depth": "refine"})


def test_the_module_weighs_the_roi_depth_term_by_its_lambda(dm, batch):
    torch.manual_seed(0)
    model = DGECN(lambda objects: DGECNExtractor(objects, **{**SMALL, "roi_depth": "refine"}), RansacEPnP(), dm.objects,
                  lambdas={"kp": 0.1, "roi_depth": 0.5})
    terms = model.training_losses(batch)
    expect = terms["loss_depth"] + terms["loss_seg"] + 0.1 * terms["loss_kp"] + 0.5 * terms["loss_roi_depth"]
    assert torch.allclose(terms["loss"], expect)


def test_roi_depth_diagnostics_score_the_hypotheses_depth_against_the_drns(dm, batch):
    torch.manual_seed(0)
    ext = DGECNExtractor(dm.objects, **{**SMALL, "roi_depth": "refine", "depth": {**SMALL["depth"], "tau": 10.0}}).eval()
    with torch.no_grad():
        out = ext(batch)
        start = ext.roi_depth_diagnostics(out, batch)
        assert start["roi_depth_abs_rel"].item() == pytest.approx(start["roi_depth_abs_rel_drn"].item(), rel=1e-6)  # nothing refined yet
        ext.roi_depth_head[-1].bias.fill_(0.5)
        out = ext(batch)
        moved = ext.roi_depth_diagnostics(out, batch)
    rois = out["rois"]
    gt = crop_rois(batch["depth"], rois["image_index"], rois["roi_center"], rois["roi_scale"], 16, mode="nearest")
    m = (gt > 0) & ext.gt_mask_cells(batch, rois)[:, None]
    z = out["roi"]["roi_depth"]
    assert moved["roi_depth_abs_rel"].item() == pytest.approx(((z - gt).abs() / gt)[m].mean().item(), rel=1e-5)
    assert moved["roi_depth_abs_rel_drn"].item() == pytest.approx(start["roi_depth_abs_rel_drn"].item(), rel=1e-6)
    assert DGECNExtractor(dm.objects, **{**SMALL, "use_depth": False}).roi_depth_diagnostics(out, batch) == {}
