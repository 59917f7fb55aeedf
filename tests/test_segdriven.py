"""extractor=segdriven: SegDriven's box-corner keypoints on DGECN's depth-free correspondence stage."""

import pytest
import torch

from dgecn.extractors import SegDrivenExtractor, bbox_keypoints

SMALL = dict(backbone={"depth": 18, "width": 0.25}, fpn_channels=16, roi_size=64, out_size=16, fuse_channels=16, num_hypotheses=16)


def test_bbox_keypoints_are_the_box_corners_and_centre():
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.2, 0.1, 0.05], [0.1, -0.1, 0.0]], dtype=torch.float64)
    kp = bbox_keypoints(pts)
    assert kp.shape == (9, 3)
    assert kp[0].tolist() == [0.0, -0.1, 0.0] and kp[7].tolist() == [0.2, 0.1, 0.05]
    assert torch.allclose(kp[8], torch.tensor([0.1, 0.0, 0.025], dtype=torch.float64))
    assert {tuple(v.tolist()) for v in kp[:8]} == {(x, y, z) for x in (0.0, 0.2) for y in (-0.1, 0.1) for z in (0.0, 0.05)}


def test_segdriven_uses_its_keypoints_in_losses_and_correspondences(dm, batch):
    ext = SegDrivenExtractor(dm.objects, **SMALL)
    oid = int(batch["inst"]["obj_id"][0])
    assert torch.allclose(ext.keypoints_of(torch.tensor([oid]))[0], bbox_keypoints(dm.objects[oid].points.float()))
    assert ext.depth_net is None and ext.kfa is None
    out = ext(batch)
    terms = ext.losses(out, batch)
    assert set(terms) == {"loss_seg", "loss_kp", "loss_kp_dist", "kp_vs_centre"} and all(torch.isfinite(v) for v in terms.values())
    corr = ext.correspondences(out, batch)
    assert torch.allclose(corr.x3d[0, :, 0], bbox_keypoints(dm.objects[oid].points.float()))
    fps = SegDrivenExtractor(dm.objects, keypoints="fps", **SMALL)
    assert torch.allclose(fps.keypoints_of(torch.tensor([oid]))[0], dm.objects[oid].keypoints[:9].float())
    with pytest.raises(ValueError, match="no depth"):
        SegDrivenExtractor(dm.objects, use_depth=True, **SMALL)
    with pytest.raises(ValueError, match="keypoints must be one of"):
        SegDrivenExtractor(dm.objects, keypoints="corners", **SMALL)
    with pytest.raises(ValueError, match="9 groups"):
        SegDrivenExtractor(dm.objects, num_groups=5, **SMALL)
