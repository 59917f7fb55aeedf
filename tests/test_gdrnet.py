"""extractor=gdrnet: dense xyz / mask / region maps, their targets, both correspondence forms."""

import numpy as np
import pytest
import torch

from dgecn.extractors import GDRNetExtractor
from dgecn.pnp.oracle import solve_pnp_inliers

SMALL = dict(backbone={"depth": 18, "width": 0.25}, fpn_channels=16, roi_size=64, out_size=16, fuse_channels=16, num_hypotheses=16, num_regions=64)


def test_gdrnet_losses_and_both_forms(dm, batch):
    torch.manual_seed(0)
    ext = GDRNetExtractor(dm.objects, **SMALL)
    out = ext(batch)
    terms = ext.losses(out, batch)
    assert set(terms) == {"loss_seg", "loss_kp", "loss_xyz", "loss_mask", "loss_region"}
    assert all(torch.isfinite(v) for v in terms.values())
    assert float(terms["loss_kp"]) == pytest.approx(float(terms["loss_xyz"] + terms["loss_mask"] + terms["loss_region"]), rel=1e-5)
    out["roi"]["vis_logit"] = torch.full_like(out["roi"]["vis_logit"], 5.0)  # every cell inside
    corr = ext.correspondences(out, batch)
    n = batch["inst"]["obj_id"].shape[0]
    assert corr.maps.shape == (n, ext.map_channels, 16, 16) and ext.map_channels == 69 and corr.mask.all()
    assert corr.x3d.shape == (n, 9, 16, 3) and corr.valid.any()
    (corr.x3d * corr.valid[..., None]).sum().backward()  # L_p reaches the xyz head through x3d
    assert ext.corr_head[-1].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="map_channels must be 5"):
        GDRNetExtractor(dm.objects, **SMALL, map_channels=10)
    with pytest.raises(ValueError, match="no depth"):
        GDRNetExtractor(dm.objects, **SMALL, use_depth=True)


def test_the_gt_maps_give_the_gt_pose_through_the_sparse_form(dm, batch):
    """With the datamodule's xyz and mask targets in place of the predictions, EPnP + LM on the
    sparse pairs (cell, xyz) recovers each instance's GT pose."""
    ext = GDRNetExtractor(dm.objects, **{**SMALL, "roi_size": 256, "out_size": 64, "num_hypotheses": 512}).eval()  # data.out_size: no pooling
    with torch.no_grad():
        out = ext(batch)
    xyz_t, mask_t, _ = ext._targets(batch)
    out["roi"]["xyz"] = xyz_t
    out["roi"]["vis_logit"] = torch.where(mask_t, 10.0, -10.0)
    corr = ext.correspondences(out, batch)
    inst = batch["inst"]
    checked = 0
    for i in range(corr.num_instances):
        m = corr.valid[i].reshape(-1).numpy()
        if m.sum() < 20:
            continue
        R, t, ok = solve_pnp_inliers(corr.x3d[i].reshape(-1, 3).numpy()[m], corr.x2d[i].reshape(-1, 2).numpy()[m], corr.K[i].numpy())
        assert ok
        angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ inst["R"][i].numpy()) - 1) / 2, -1, 1)))
        assert angle < 1.0 and np.linalg.norm(t - inst["t"][i].numpy()) < 0.005, (i, angle, t, inst["t"][i])
        checked += 1
    assert checked >= 2


def test_targets_on_a_coarser_grid_are_the_masked_block_means(dm, batch):
    ext = GDRNetExtractor(dm.objects, **SMALL)  # grid 16, data.out_size 64
    xyz, mask, regions = ext._targets(batch)
    fine = batch["inst"]["xyz"]
    known = (fine.abs().sum(1) > 0)
    i, v, u = torch.nonzero(mask)[0]
    block, kb = fine[i, :, 4 * v : 4 * v + 4, 4 * u : 4 * u + 4], known[i, 4 * v : 4 * v + 4, 4 * u : 4 * u + 4]
    assert torch.allclose(xyz[i, :, v, u], block[:, kb].mean(-1), atol=1e-6)
    assert regions.shape == mask.shape == (fine.shape[0], 16, 16) and (regions[mask] >= 0).all()
