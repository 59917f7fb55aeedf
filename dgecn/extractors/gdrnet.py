"""``extractor=gdrnet``: GDR-Net's geometry maps (Wang et al., CVPR 2021) in the project's room.

What is GDR-Net's (read from the paper and ``THU-DA-6D-Pose-Group/GDR-Net``; our code): per
cell of the zoom-in RoI, the model-frame coordinates of the surface point it sees (the dense
xyz map, regressed normalised by the object's extent, ``(xyz - min) / extent`` in [0, 1]), the
visible mask, and the surface region it belongs to (``num_regions`` FPS regions + the
background); losses: L1 on the normalised xyz inside the visible mask, binary cross-entropy on
the mask, cross-entropy on the regions inside the mask. The datamodule already renders these
targets (``inst["xyz"]``, ``mask_visib``, ``regions`` at ``data.out_size``; average-pooled to the
extractor's grid when ``data.out_size`` is a multiple of it).

The room's (``DGECNExtractor``): the full-image backbone + FPN + segmentation that finds the
instances, the RoI crop and its fused features; no depth.

Ours, not GDR-Net's: with ``extractor.symmetry_aware=true`` the xyz and region targets of a
symmetric object are those of its canonical equivalent pose (``closest_symmetric_pose``, as for
the keypoint extractors): a flipped brick shows the same image, so it gets the same targets
instead of one of two that the head can only average. GDR-Net's release trains on the annotated
pose (its symmetric objects rely on the symmetry-aware point-matching loss), which stays the
default.

Two forms of the same prediction:

* dense, for ``pnp=patch pnp.in_channels=<map_channels>``: GDR-Net's Patch-PnP input, the
  normalised xyz (3), the cells' RoI coordinates (2) and the region attention (softmax,
  ``num_regions``), with the predicted mask;
* sparse, for every other head: the predicted-mask cells grouped by the keypoint nearest to
  their predicted xyz (``num_groups`` keypoint regions), the ``num_hypotheses`` most confident of
  each group, with ``x2d`` = the cell, ``x3d`` = its predicted xyz (a dense 2D-3D pair,
  differentiable in x3d) and ``weight`` = mask probability x region confidence.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import nn

from ..geometry import roi_cell_to_image
from ..losses import xyz_loss
from ..objects import ObjectModel
from .base import Correspondences
from .dense_targets import pool_dense_targets
from .dgecn import DGECNExtractor, _conv_bn

__all__ = ["GDRNetExtractor"]


class GDRNetExtractor(DGECNExtractor):
    """GDR-Net: dense xyz, visible mask and surface regions per RoI cell.

    Args:
        objects: ``obj_id -> ObjectModel``.
        num_regions: surface regions (``data.num_regions``).
        map_channels: the dense form's channel count, ``5 + num_regions`` (checked; set
            ``pnp.in_channels`` to it for Patch-PnP on the maps).
        xyz_weight, mask_weight, region_weight: the three terms inside ``loss_kp``, which the
            module weighs again by ``model.lambdas.kp`` (conf/extractor/gdrnet.yaml sets 10 each,
            so that 10 x 0.1 = 1 beside L_p, GDR-Net's own balance).
        **kwargs: ``DGECNExtractor`` arguments; ``use_depth`` must stay false; with
            ``symmetry_aware`` every object needs its ``regions`` centres (``num_regions`` of them).
    """

    dense_x3d = True
    reads_xyz_targets = True  # its L_xyz / L_region targets (inst["xyz"], inst["regions"])
    supports_roi_depth = False  # no depth: extractor.roi_depth stays drn
    supports_xyz_aux = False  # its own forward_rois: extractor.xyz_aux stays false
    supports_keypoint_heatmap = False  # its own forward_rois (coordinates): extractor.keypoint_head stays offset
    keypoint_cells = False  # per-cell 3D coordinates, not keypoints: no keypoint diagnostics
    gives_depth_points = False  # feat: RGB only, its 3D points are 0

    @property
    def map_channels(self) -> int:
        """GDR-Net's maps: normalised xyz (3), the cells' coordinates (2), region attention."""
        return 5 + self.num_regions

    def __init__(self, objects: Mapping[int, ObjectModel], num_regions: int = 64, map_channels: int | None = None, xyz_weight: float = 1.0,
                 mask_weight: float = 1.0, region_weight: float = 1.0, **kwargs) -> None:
        if kwargs.get("use_depth", False):
            raise ValueError("extractor=gdrnet has no depth: extractor.use_depth must be false")
        kwargs["use_depth"] = False
        super().__init__(objects, **kwargs)
        self.num_regions = int(num_regions)
        if map_channels is not None and int(map_channels) != 5 + self.num_regions:
            raise ValueError(f"extractor.map_channels must be 5 + extractor.num_regions = {5 + self.num_regions}, got {map_channels}")
        self.weights = {"xyz": float(xyz_weight), "mask": float(mask_weight), "region": float(region_weight)}
        ids = self.obj_ids.tolist()
        if self.symmetry_aware:
            bad = [i for i in ids if objects[i].regions is None or objects[i].regions.shape[0] != self.num_regions]
            if bad:
                raise ValueError(f"extractor=gdrnet extractor.symmetry_aware=true recomputes the region labels: objects {bad} "
                                 f"have no {self.num_regions} region centres (ObjectModel.regions; extractor.num_regions = data.num_regions)")
            self.register_buffer("region_centres", torch.stack([objects[i].regions.float() for i in ids]), persistent=False)  # (O, Q, 3)
        fuse = self.corr_head[0][0].in_channels
        width = self.corr_head[0][0].out_channels
        self.per_object = 4 + self.num_regions + 1  # xyz, mask, regions + background
        outputs = self.per_object * (len(ids) if self.class_aware else 1)
        self.corr_head = nn.Sequential(_conv_bn(fuse, width), _conv_bn(width, width), nn.Conv2d(width, outputs, 1))

    # ------------------------------------------------------------------ forward
    def forward_rois(self, batch: dict, image_out: dict, rois: dict) -> dict[str, torch.Tensor]:
        """Per-RoI maps: ``xyz_norm (n, 3, R, R)`` in [0, 1], ``xyz (n, 3, R, R)`` model-frame
        metres, ``vis_logit (n, R, R)``, ``region_logits (n, num_regions + 1, R, R)``."""
        out = self.roi_features(batch, image_out, rois)
        raw = self.head_outputs(out.pop("fused"), rois)
        cls = self.class_of[rois["obj_id"]] - 1
        out["xyz_norm"] = torch.sigmoid(raw[:, :3])
        out["xyz"] = out["xyz_norm"] * self.xyz_extent[cls][..., None, None] + self.xyz_min[cls][..., None, None]
        out["vis_logit"] = raw[:, 3]
        out["region_logits"] = raw[:, 4:]
        return out

    # ------------------------------------------------------------------ losses
    def _targets(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The datamodule's per-instance targets on this grid: ``xyz (n, 3, R, R)`` metres,
        ``mask (n, R, R)`` bool, ``regions (n, R, R)`` long (-1 = none)."""
        inst = batch["inst"]
        xyz, regions = inst["xyz"], inst["regions"]
        if self.symmetry_aware:
            xyz, regions = self._canonical_maps(batch, xyz, regions)
        return pool_dense_targets(xyz, inst["mask_visib"], regions, inst["has_mask"], self.out_size, "extractor=gdrnet")

    def _canonical_maps(self, batch: dict, xyz: torch.Tensor, regions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The maps of ``target_pose`` (the canonical equivalent pose) from those of the annotated
        one: the camera point ``X = R x + t`` a cell sees is the same, so its model point under
        ``(R_c, t_c)`` is ``x' = R_c^T (R x + t - t_c)``; the region label is re-taken as the
        nearest centre of ``x'``. ``xyz (n, 3, S, S)`` metres (0 = unknown), ``regions (n, S, S)``."""
        inst = batch["inst"]
        R_c, t_c = self.target_pose(batch)
        A = R_c.transpose(1, 2) @ inst["R"]  # (n, 3, 3): x -> x'
        b = (R_c.transpose(1, 2) @ (inst["t"] - t_c)[..., None])[..., 0]  # (n, 3)
        known = xyz.abs().sum(1, keepdim=True) > 0
        moved = torch.where(known, torch.einsum("nij,njvu->nivu", A, xyz) + b[..., None, None], torch.zeros_like(xyz))
        centres = self.region_centres[self.class_of[inst["obj_id"]] - 1]  # (n, Q, 3)
        nearest = torch.cdist(moved.flatten(2).transpose(1, 2), centres).argmin(-1).view_as(regions)
        # the instances annotated in their canonical pose keep their maps bit for bit
        changed = ((R_c != inst["R"]).flatten(1).any(1) | (t_c != inst["t"]).any(1)).view(-1, 1, 1)
        return (torch.where(changed[:, None], moved, xyz),
                torch.where(changed & (regions >= 0), nearest, regions))

    def losses(self, outputs: dict, batch: dict) -> dict[str, torch.Tensor]:
        """``loss_seg`` (full image), ``loss_kp`` = the weighted sum of ``loss_xyz`` (L1 on the
        normalised coordinates in the GT visible mask), ``loss_mask`` (BCE) and ``loss_region``
        (CE in the mask), on the GT RoIs."""
        img, roi, rois = outputs["image"], outputs["roi"], outputs["rois"]
        terms = {"loss_seg": self.seg_loss(img, batch)}
        xyz_t, mask_t, reg_t = self._targets(batch)
        norm_t = self.normalise_xyz(xyz_t, rois["obj_id"])
        zero = roi["xyz_norm"].sum() * 0
        terms["loss_xyz"] = xyz_loss(roi["xyz_norm"], norm_t, mask_t)
        terms["loss_mask"] = F.binary_cross_entropy_with_logits(roi["vis_logit"], mask_t.to(roi["vis_logit"].dtype))
        target = torch.where(mask_t, reg_t + 1, torch.zeros_like(reg_t))  # class 0 = background
        terms["loss_region"] = F.cross_entropy(roi["region_logits"], target.clamp(0, self.num_regions)) if mask_t.any() else zero
        terms["loss_kp"] = sum(self.weights[k] * terms[f"loss_{k}"] for k in ("xyz", "mask", "region"))
        for k in ("loss_xyz", "loss_mask", "loss_region"):
            terms[k] = terms[k].detach()
        return terms

    # ---------------------------------------------------------- correspondences
    def correspondences(self, outputs: dict, batch: dict) -> Correspondences:
        """Both forms: the GDR-Net maps, and the mask cells grouped by their nearest keypoint."""
        roi, rois = outputs["roi"], outputs["rois"]
        xyz = roi["xyz"]
        n, G, R = xyz.shape[0], self.num_groups, self.out_size
        M = min(self.num_hypotheses, R * R)
        vis = torch.sigmoid(roi["vis_logit"])
        inside = vis > self.mask_threshold  # (n, R, R)
        region_prob = roi["region_logits"].softmax(1)
        score = vis * region_prob[:, 1:].amax(1)  # (n, R, R)
        # the keypoint nearest each cell's predicted point
        kp = self.keypoints_of(rois["obj_id"])  # (n, G, 3)
        pts = xyz.flatten(2).transpose(1, 2)  # (n, RR, 3)
        nearest = torch.cdist(pts.detach(), kp).argmin(-1)  # (n, RR)
        member = (nearest[:, None] == torch.arange(G, device=xyz.device).view(1, G, 1)) & inside.flatten(1)[:, None]  # (n, G, RR)
        s = torch.where(member, score.flatten(1)[:, None].expand(n, G, R * R), torch.full_like(member, -1.0, dtype=score.dtype))
        top = s.topk(M, dim=-1).indices  # (n, G, M)
        valid = torch.gather(member, 2, top)
        weight = torch.gather(s, 2, top).clamp_min(0.0)
        cells = roi["cells"].reshape(1, 1, R * R, 2).expand(n, G, R * R, 2)
        x_cells = torch.gather(cells, 2, top[..., None].expand(n, G, M, 2))
        x2d = roi_cell_to_image(x_cells, rois["roi_center"], rois["roi_scale"], R)
        x3d = torch.gather(pts[:, None].expand(n, G, R * R, 3), 2, top[..., None].expand(n, G, M, 3))
        rgb = torch.gather(roi["rgb_out"].flatten(2).transpose(1, 2)[:, None].expand(n, G, R * R, 3), 2, top[..., None].expand(n, G, M, 3))
        feat = torch.cat((torch.zeros_like(rgb), rgb), -1)
        coords = (roi["cells"] / R - 0.5).permute(2, 0, 1)[None].expand(n, 2, R, R)
        maps = torch.cat((roi["xyz_norm"], coords, region_prob[:, 1:]), 1)  # (n, 5 + num_regions, R, R)
        return Correspondences(
            x2d=x2d, x3d=x3d, weight=weight, valid=valid, K=batch["K"][rois["image_index"]],
            roi_center=rois["roi_center"], roi_scale=rois["roi_scale"], obj_id=rois["obj_id"], feat=feat,
            maps=maps, mask=inside, site_out_res=float(R),
        )
