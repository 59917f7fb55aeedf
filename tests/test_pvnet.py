"""extractor=pvnet: vector-field losses, RANSAC voting in the RoI, correspondences."""

import pytest
import torch

from dgecn.extractors import PVNetExtractor
from dgecn.geometry import roi_cell_to_image

SMALL = dict(backbone={"depth": 18, "width": 0.25}, fpn_channels=16, roi_size=64, out_size=16, fuse_channels=16, use_depth=False,
             num_hypotheses=32, seg_gamma=0.0)


def test_pvnet_losses_and_correspondences_have_the_contract_shapes(dm, batch):
    torch.manual_seed(0)
    ext = PVNetExtractor(dm.objects, **SMALL)
    out = ext(batch)
    terms = ext.losses(out, batch)
    assert set(terms) == {"loss_seg", "loss_kp", "loss_vec"} and all(torch.isfinite(v) for v in terms.values())
    assert float(terms["loss_kp"]) == pytest.approx(float(terms["loss_vec"]))  # vector_weight 1 here
    out["roi"]["mask_prob"] = torch.ones_like(out["roi"]["mask_prob"])  # the untrained segmentation finds nothing
    corr = ext.correspondences(out, batch)
    n = batch["inst"]["obj_id"].shape[0]
    assert corr.x2d.shape == (n, 9, 32, 2) and corr.feat.shape == (n, 9, 32, 6)
    assert ((corr.weight >= 0) & (corr.weight <= 1)).all() and (corr.feat[..., :3] == 0).all()  # no depth
    assert corr.valid.float().mean() > 0.9
    # L_p reaches the vector head through the voting
    (corr.x2d * corr.valid[..., None]).sum().backward()
    assert ext.corr_head[-1].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="inlier_cos"):
        PVNetExtractor(dm.objects, **SMALL, inlier_cos=1.5)


def test_the_gt_vector_field_votes_the_gt_keypoints(dm, batch):
    """With the GT unit vectors and the GT mask in place of the predictions, the hypothesis with
    the largest inlier ratio of every keypoint is the keypoint's projection."""
    ext = PVNetExtractor(dm.objects, **SMALL).eval()
    with torch.no_grad():
        out = ext(batch)
    roi, rois = out["roi"], out["rois"]
    kp = ext.gt_keypoint_cells(batch, roi)  # (n, G, 2) cells
    to_kp = kp[:, :, None, None] - roi["cells"]
    roi["vectors"] = to_kp / to_kp.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    mask = ext.gt_mask_cells(batch, rois)
    roi["mask_prob"] = mask.float()
    corr = ext.correspondences(out, batch)
    big = mask.flatten(1).sum(1) >= 8  # instances with a usable mask
    best = corr.weight.argmax(-1, keepdim=True)  # (n, G, 1)
    top = torch.gather(corr.x2d, 2, best[..., None].expand(-1, -1, 1, 2))[:, :, 0]
    want = roi_cell_to_image(kp, rois["roi_center"], rois["roi_scale"], ext.out_size)
    assert big.sum() >= 2
    assert (top[big] - want[big]).norm(dim=-1).max() < 0.05  # pixels
    assert (torch.gather(corr.weight, 2, best)[big] > 0.9).all()
