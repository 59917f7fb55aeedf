"""``extractor=pvnet``: PVNet (Peng et al., CVPR 2019) in the project's extractor room.

What is PVNet's (read from the paper and ``zju3dv/clean-pvnet``; our code):

* segmentation of the object plus, per pixel of the object and per keypoint (the 8 FPS
  surface keypoints + the centre), a 2D unit vector pointing to the keypoint's projection;
* losses: smooth-L1 between the predicted vectors and the GT unit vectors over the object's
  pixels, normalised by their number and the 2G channels, beside the segmentation loss, 1:1;
* RANSAC voting (``voting.py``): hypotheses = intersections of the lines of pixel pairs,
  scored by the fraction of the mask voting for them (``cos >= 0.999``).

What is the room's (shared with ``DGECNExtractor``, whose machinery this class reuses): the
full-image backbone + FPN + segmentation that finds the instances, and the zoom-in RoI on
which the vector field is predicted (the original predicts on the full image; the RoI keeps
one network for every extractor). No depth: ``use_depth=false`` in ``conf/extractor/pvnet.yaml``.

Correspondences: per keypoint the ``num_hypotheses`` voting hypotheses with their inlier ratios
as weights (the distribution whose mean and covariance PVNet's uncertainty-driven PnP uses),
differentiable in the vector field, so L_p reaches the network. ``feat`` holds no 3D point (0,
no depth) and the RoI's colour at the hypothesis.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from ..geometry import roi_cell_to_image
from ..objects import ObjectModel
from .base import Correspondences
from .dgecn import DGECNExtractor, _conv_bn
from .voting import ransac_voting

__all__ = ["PVNetExtractor"]


class PVNetExtractor(DGECNExtractor):
    """PVNet: per-cell unit vectors to the keypoints + RANSAC voting.

    Args:
        objects: ``obj_id -> ObjectModel`` (keypoints: FPS + centre).
        inlier_cos: the voting's inlier test on the cosine (clean-pvnet: 0.999).
        vote_seed: seed of the pair sampling (the same hypotheses for the same field).
        vector_weight: the vector loss' weight inside ``loss_kp`` (with ``model.lambdas.kp`` it
            sets PVNet's 1:1 ratio to the segmentation loss).
        **kwargs: ``DGECNExtractor`` arguments (backbone, RoI and grid sizes, segmentation).
    """

    map_channels = None  # sparse form only
    supports_roi_depth = False  # no depth: extractor.roi_depth stays drn
    supports_xyz_aux = False  # its own forward_rois: extractor.xyz_aux stays false
    supports_keypoint_heatmap = False  # its own forward_rois (vectors): extractor.keypoint_head stays offset
    keypoint_cells = False  # per-cell unit vectors, not keypoints: no keypoint diagnostics
    gives_depth_points = False  # feat: RGB only, its 3D points are 0

    def __init__(self, objects: Mapping[int, ObjectModel], inlier_cos: float = 0.999, vote_seed: int = 0, vector_weight: float = 1.0, **kwargs) -> None:
        super().__init__(objects, **kwargs)
        if not 0 < inlier_cos < 1:
            raise ValueError(f"extractor.inlier_cos must be in (0, 1), got {inlier_cos}")
        self.inlier_cos, self.vote_seed, self.vector_weight = float(inlier_cos), int(vote_seed), float(vector_weight)
        fuse = self.corr_head[0][0].in_channels
        width = self.corr_head[0][0].out_channels
        outputs = 2 * self.num_groups * (self.obj_ids.numel() if self.class_aware else 1)
        self.corr_head = nn.Sequential(_conv_bn(fuse, width), nn.Conv2d(width, outputs, 1))

    def forward_rois(self, batch: dict, image_out: dict, rois: dict) -> dict[str, torch.Tensor]:
        """Per-RoI maps: ``vectors (n, G, R, R, 2)`` (raw, PVNet's loss is on them), the mask
        probability and the RoI's colour and intrinsics."""
        out = self.roi_features(batch, image_out, rois)
        n, R = rois["obj_id"].shape[0], self.out_size
        raw = self.head_outputs(out.pop("fused"), rois).view(n, self.num_groups, 2, R, R)
        out["vectors"] = raw.permute(0, 1, 3, 4, 2)
        return out

    def losses(self, outputs: dict, batch: dict) -> dict[str, torch.Tensor]:
        """``loss_seg`` and ``loss_kp`` (the weighted vector loss) on the GT RoIs, and
        ``loss_vec`` (the unweighted smooth-L1)."""
        img, roi, rois = outputs["image"], outputs["roi"], outputs["rois"]
        terms = {"loss_seg": self.seg_loss(img, batch)}
        to_kp = self.gt_keypoint_cells(batch, roi)[:, :, None, None] - roi["cells"]  # (n, G, R, R, 2)
        target = to_kp / to_kp.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        m = self.gt_mask_cells(batch, rois)[:, None, :, :, None].expand_as(target)
        vec = F.smooth_l1_loss(roi["vectors"][m], target[m], reduction="mean") if m.any() else roi["vectors"].sum() * 0
        terms["loss_vec"] = vec.detach()
        terms["loss_kp"] = self.vector_weight * vec
        return terms

    def correspondences(self, outputs: dict, batch: dict) -> Correspondences:
        """RANSAC voting in each RoI's predicted mask: ``num_hypotheses`` hypotheses per keypoint,
        weighted by their inlier ratios."""
        roi, rois = outputs["roi"], outputs["rois"]
        vec = roi["vectors"]
        n, G, R = vec.shape[0], self.num_groups, self.out_size
        inside = roi["mask_prob"] > self.mask_threshold  # (n, R, R)
        pts = roi["cells"].reshape(1, R * R, 2).expand(n, R * R, 2)
        gen = torch.Generator(device=vec.device).manual_seed(self.vote_seed)
        hyp, ratio, ok = ransac_voting(pts, vec.reshape(n, G, R * R, 2), inside.reshape(n, R * R), self.num_hypotheses, self.inlier_cos, gen)
        M = hyp.shape[2]
        x2d = roi_cell_to_image(hyp, rois["roi_center"], rois["roi_scale"], R)
        # the RoI's colour at each hypothesis (bilinear; 0 outside the RoI), no 3D point (no depth)
        grid = ((hyp.detach() + 0.5) / R * 2 - 1).reshape(n, G * M, 1, 2)
        rgb = F.grid_sample(roi["rgb_out"], grid, align_corners=False, padding_mode="zeros")[..., 0].permute(0, 2, 1).reshape(n, G, M, 3)
        feat = torch.cat((torch.zeros_like(rgb), rgb), -1)
        x3d = self.keypoints_of(rois["obj_id"])[:, :, None].expand(n, G, M, 3).contiguous()
        return Correspondences(
            x2d=x2d, x3d=x3d, weight=ratio, valid=ok, K=batch["K"][rois["image_index"]],
            roi_center=rois["roi_center"], roi_scale=rois["roi_scale"], obj_id=rois["obj_id"], feat=feat,
            mask=None, maps=None, site_out_res=float(R),
        )
