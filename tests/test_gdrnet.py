"""extractor=gdrnet: dense xyz / mask / region maps, their targets, both correspondence forms."""

import dataclasses

import numpy as np
import pytest
import torch

from dgecn.extractors import GDRNetExtractor
from dgecn.modules import DGECN
from dgecn.pnp import RansacEPnP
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


def test_the_module_sums_gdrnets_terms_once_through_lambda_kp(dm, batch):
    """L = l2 L_s + l3 loss_kp: GDR-Net's loss_xyz, loss_mask and loss_region are inside its
    loss_kp (by the extractor's weights) and are logged detached; the module does not add its
    loss_xyz again through model.lambdas.xyz (DGECN's xyz_aux term)."""
    torch.manual_seed(0)
    model = DGECN(lambda objects: GDRNetExtractor(objects, **SMALL, xyz_weight=2.0, mask_weight=0.5, region_weight=3.0),
                  RansacEPnP(), dm.objects, lambdas={"seg": 1.0, "kp": 0.1, "xyz": 7.0})
    terms = model.training_losses(batch)
    assert torch.allclose(terms["loss_kp"], 2.0 * terms["loss_xyz"] + 0.5 * terms["loss_mask"] + 3.0 * terms["loss_region"])
    assert torch.allclose(terms["loss"], terms["loss_seg"] + 0.1 * terms["loss_kp"])
    assert not terms["loss_xyz"].requires_grad and terms["loss"].requires_grad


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


def test_symmetry_aware_xyz_and_region_targets_do_not_depend_on_which_equivalent_pose_is_annotated(dm, batch):
    """A symmetric object annotated with an equivalent pose (its maps re-expressed in it) gets the
    same xyz and region targets with symmetry_aware; without it they differ. Asymmetric objects
    keep the annotated pose's targets either way."""
    inst = batch["inst"]
    sym = torch.tensor([dm.objects[int(o)].sym_R.shape[0] > 1 for o in inst["obj_id"]])
    assert sym.any() and (~sym).any()
    R2, t2, xyz2, reg2 = inst["R"].clone(), inst["t"].clone(), inst["xyz"].clone(), inst["regions"].clone()
    for i in torch.nonzero(sym)[:, 0].tolist():  # annotate an equivalent pose (R S, R s + t) instead
        obj = dm.objects[int(inst["obj_id"][i])]
        S, s = obj.sym_R[obj.sym_R.shape[0] // 2].float(), obj.sym_t[obj.sym_R.shape[0] // 2].float()
        R2[i], t2[i] = inst["R"][i] @ S, inst["R"][i] @ s + inst["t"][i]
        known = inst["xyz"][i].abs().sum(0) > 0
        x = inst["xyz"][i].permute(1, 2, 0)[known]  # (k, 3) model points under the annotated pose
        x2 = (x - s) @ S  # S^T (x - s): the same camera points under the equivalent pose
        xyz2[i].permute(1, 2, 0)[known] = x2
        reg2[i][known] = torch.cdist(x2, obj.regions).argmin(-1)
    flipped = {**batch, "inst": {**inst, "R": R2, "t": t2, "xyz": xyz2, "regions": reg2}}
    aware = GDRNetExtractor(dm.objects, **{**SMALL, "symmetry_aware": True})
    plain = GDRNetExtractor(dm.objects, **SMALL)
    (xyz_a, mask_a, reg_a), (xyz_f, mask_f, reg_f) = aware._targets(batch), aware._targets(flipped)
    assert torch.equal(mask_a, mask_f)
    m = mask_a[:, None].expand_as(xyz_a)
    assert torch.allclose(xyz_a[m], xyz_f[m], atol=2e-3)  # metres; the cone's sampled symmetry
    assert (reg_a[mask_a] == reg_f[mask_a]).float().mean() > 0.97
    xyz_p, _, reg_p = plain._targets(batch)
    assert torch.equal(xyz_a[~sym], xyz_p[~sym])
    assert torch.equal(reg_a[~sym][mask_a[~sym]], reg_p[~sym][mask_a[~sym]])
    moved = (xyz_p - plain._targets(flipped)[0]).norm(dim=1)[sym][mask_a[sym]]
    assert moved.amax() > 0.01  # without it the flipped annotation moves the targets by centimetres
    no_regions = {k: dataclasses.replace(o, regions=None) for k, o in dm.objects.items()}
    with pytest.raises(ValueError, match="symmetry_aware=true recomputes the region labels"):
        GDRNetExtractor(no_regions, **{**SMALL, "symmetry_aware": True})
