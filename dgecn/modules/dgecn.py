"""``DGECN``: the composite module, image to pose, ``L = l1 L_d + l2 L_s + l3 L_k + l4 L_p``."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Mapping

import torch
from torch import nn

from ..extractors.base import Correspondences
from ..objects import ObjectModel, ObjectTable
from ..pnp.base import PnPHead, PoseEstimate
from ..pnp.depth_refine import refine_depth_along_ray
from ..pnp.icp_refine import refine_icp
from .base import PoseModule, build_part, check_head_reads_extractor, pose_targets

__all__ = ["DGECN", "match_instances"]

log = logging.getLogger(__name__)

LAMBDA_KEYS = ("depth", "seg", "kp", "pose", "roi_depth", "xyz")


def match_instances(t_image: torch.Tensor, t_obj: torch.Tensor, p_image: torch.Tensor, p_obj: torch.Tensor, p_score: torch.Tensor) -> torch.Tensor:
    """For each target instance ``(image, obj_id)`` the row of the best-scored predicted
    instance of that object in that image, or -1 (a missed instance). ``(N,)`` long."""
    same = (t_image[:, None] == p_image[None]) & (t_obj[:, None] == p_obj[None])  # (N, m)
    if same.numel() == 0:
        return torch.full_like(t_image, -1)
    scored = torch.where(same, p_score[None].expand_as(same), torch.full_like(same, -1.0, dtype=p_score.dtype))
    best = scored.argmax(1)
    return torch.where(same.any(1), best, torch.full_like(best, -1))


def known_gt_depth(batch: dict) -> torch.Tensor:
    """``(B, 1, H, W)`` bool: the pixels with a GT depth (> 0, in images with ``has_depth``)."""
    return (batch["depth"] > 0) & batch["has_depth"].view(-1, 1, 1, 1)


def with_gt_depth(image_out: dict[str, torch.Tensor], batch: dict) -> dict[str, torch.Tensor]:
    """``image_out`` with its ``depth (B, 1, H, W)`` metres replaced by the batch's GT depth where
    that is known (> 0, in images with ``has_depth``); the DRN's elsewhere (``model.test_depth=gt``),
    and ``depth_gt_known (B, 1, H, W)`` bool, where it is (an RoI depth head, ``extractor.roi_depth=refine``,
    then reads the GT there too)."""
    if "depth" not in image_out:
        raise ValueError("model.test_depth=gt replaces the extractor's depth map, and this extractor has none (it runs no depth net: extractor.use_depth=false without extractor.depth_net=true)")
    if "depth" not in batch or not bool(batch["has_depth"].any()):
        raise ValueError("model.test_depth=gt needs GT depth in the evaluated split (BOP depth/ images); this batch has none")
    gt, known = batch["depth"].to(image_out["depth"]), known_gt_depth(batch)
    return {**image_out, "depth": torch.where(known, gt, image_out["depth"]), "depth_gt_known": known}


class DGECN(PoseModule):
    """Image to pose: an extractor (``extractor=dgecn``) and a PnP head, trained end to end.

    Training uses the GT instances' RoIs (the datamodule's dynamic zoom-in); validation and test
    find the instances with the extractor's segmentation (``test_instances=pred``), take the
    GT ones (``gt``, to isolate the pose stage) or the boxes of a BOP detections file
    (``file``, with ``data.detections=PATH``; as BOP's default detections). Every instance of an image goes through one
    forward. A GT instance with no predicted instance of its object counts as a failure.
    ``test_depth=gt`` puts the GT depth map in place of the DRN's wherever the GT is known (the
    extractor's depth features and the hypotheses' 3D points then see exact depth): the pose
    the network would reach with a perfect depth network.

    Args:
        extractor: the extractor, or a partial of it called with ``objects`` (its config is a
            ``_partial_``: it is built for the dataset's objects).
        head: the PnP head.
        objects: ``obj_id -> ObjectModel``.
        lambdas: ``{depth, seg, kp, pose, roi_depth, xyz}``: the weights l1..l4 of L_d, L_s, L_k,
            L_p (the paper gives no values; see conf/model/dgecn.yaml) and of ``loss_roi_depth``
            (``extractor.roi_depth=refine``) and ``loss_xyz`` (``extractor.xyz_aux``), our additions. ``pose`` is used as 0 for a head that
            is not differentiable (RANSAC-EPnP): the extractor then trains on its own losses.
        pose_from_step: L_p is added from this training step on (the head first sees
            correspondences that have started to make sense).
        test_instances: ``pred``, ``gt`` or ``file``.
        test_depth: ``pred`` (the DRN's depth) or ``gt`` (validation and test read the GT depth).
        test_refine: ``none``, ``depth`` or ``icp``: validation and test move each pose along its viewing
            ray until the model rendered at it meets the hypotheses' 3D points in depth
            (``depth``: ``dgecn.pnp.depth_refine``; for exact depth, ``test_depth=gt`` or an RGB-D sensor's),
            or align the model with the RoI's dense depth points inside its predicted mask by ICP
            (``icp``: ``dgecn.pnp.icp_refine``; ours, not the paper's).
        depth_refine: ``{iterations, cells_per_diameter, points}`` of ``test_refine=depth`` (points:
            the model points rendered, at most this many per object).
        icp_refine: ``{iterations, points, max_points, trim, accept_ratio, starts, start_angle}`` of
            ``test_refine=icp`` (points: the model points paired with, at most this many per object;
            max_points: the RoI's observed points that take part, at most this many; starts: ICP
            from the pose and ``starts - 1`` turns of it by ``start_angle`` radians, the best fit kept).
        pose_grad_x2d: L_p's gradient reaches the sparse hypotheses' 2D positions, so the keypoint
            head learns from L_p as from L_k (the paper's end to end). ``False`` detaches them:
            L_p trains the head and, through the hypotheses' features (their confidences),
            the network; the keypoints' positions learn from L_k alone.
        **base: ``PoseModule`` arguments.
    """

    def __init__(
        self,
        extractor: nn.Module | Callable[..., nn.Module],
        head: PnPHead,
        objects: Mapping[int, ObjectModel],
        lambdas: Mapping[str, float] | None = None,
        pose_from_step: int = 0,
        test_instances: str = "pred",
        pose_grad_x2d: bool = True,
        test_depth: str = "pred",
        test_refine: str = "none",
        depth_refine: Mapping[str, int] | None = None,
        icp_refine: Mapping[str, float] | None = None,
        **base,
    ) -> None:
        super().__init__(objects, **base)
        self.save_plain_hyperparameters(ignore=["extractor", "head", "objects", "optimizer", "scheduler"])
        self.extractor = build_part(extractor, self.objects)
        check_head_reads_extractor(self.extractor, head)
        self.head = head
        lam = dict(lambdas or {})
        unknown = sorted(set(lam) - set(LAMBDA_KEYS))
        if unknown:
            raise ValueError(f"model.lambdas: unknown keys {unknown}; expected {list(LAMBDA_KEYS)}")
        self.lambdas = {k: float(lam.get(k, 1.0)) for k in LAMBDA_KEYS}
        bad = {k: v for k, v in self.lambdas.items() if not v >= 0}
        if bad:
            raise ValueError(f"model.lambdas must be >= 0, got {bad}")
        if not head.differentiable and self.lambdas["pose"] > 0:
            log.info("pnp head %s is not differentiable: lambda4 (pose) = 0, the extractor trains on L_d, L_s, L_k", type(head).__name__)
            self.lambdas["pose"] = 0.0
        if test_instances not in ("pred", "gt", "file"):
            raise ValueError(f"model.test_instances must be pred, gt or file, got {test_instances!r}")
        if test_depth not in ("pred", "gt"):
            raise ValueError(f"model.test_depth must be pred or gt, got {test_depth!r}")
        self.test_instances, self.test_depth, self.pose_from_step = test_instances, test_depth, int(pose_from_step)
        self._init_test_refine(test_refine, {"depth_refine": depth_refine, "icp_refine": icp_refine})
        self.pose_grad_x2d = bool(pose_grad_x2d)
        self.freeze(self.freeze_names)

    #: model.test_refine -> (the config block of its options, their names)
    REFINE_OPTIONS = {"depth": ("depth_refine", ("iterations", "cells_per_diameter", "points")),
                      "icp": ("icp_refine", ("iterations", "points", "max_points", "trim", "accept_ratio", "starts", "start_angle"))}

    def _init_test_refine(self, test_refine: str, options: Mapping[str, Mapping[str, float] | None]) -> None:
        if test_refine not in ("none", *self.REFINE_OPTIONS):
            raise ValueError(f"model.test_refine must be none, depth or icp, got {test_refine!r}")
        self.test_refine = test_refine
        if test_refine == "none":
            return
        if not getattr(self.extractor, "gives_depth_points", False):
            raise ValueError(f"model.test_refine={test_refine} compares the model with the 3D points the extractor reads from its depth map, and "
                             f"{type(self.extractor).__name__} gives none (it runs no depth net: extractor.use_depth=false without "
                             "extractor.depth_net=true, or an extractor without depth); use model.test_refine=none")
        block, names = self.REFINE_OPTIONS[test_refine]
        opts = dict(options.get(block) or {})
        if set(opts) != set(names):
            raise ValueError(f"model.{block} needs exactly {', '.join(names)}; got {sorted(opts)}")
        if test_refine == "depth":
            self.depth_refine = {k: int(v) for k, v in opts.items()}
            if self.depth_refine["iterations"] < 1 or self.depth_refine["cells_per_diameter"] < 2 or self.depth_refine["points"] < 1:
                raise ValueError(f"model.depth_refine: iterations >= 1, cells_per_diameter >= 2 and points >= 1 expected, got {self.depth_refine}")
        else:
            self.icp_refine = {"iterations": int(opts["iterations"]), "points": int(opts["points"]), "max_points": int(opts["max_points"]),
                               "trim": float(opts["trim"]), "accept_ratio": float(opts["accept_ratio"]),
                               "starts": int(opts["starts"]), "start_angle": float(opts["start_angle"])}
            icp = self.icp_refine
            if min(icp["iterations"], icp["points"], icp["max_points"], icp["starts"]) < 1 or not 0.0 < icp["trim"] <= 1.0 or not icp["accept_ratio"] > 0.0:
                raise ValueError(f"model.icp_refine: iterations, points, max_points and starts >= 1, trim in (0, 1] and accept_ratio > 0 expected, got {icp}")
            opts = icp
        # not in the state dict: a checkpoint loads whatever test_refine it was trained with
        self.register_buffer("refine_points", ObjectTable(self.objects, int(opts["points"])).points, persistent=False)

    def refine_on_depth(self, est: PoseEstimate, corr: Correspondences) -> PoseEstimate:
        """``est`` with its translations moved along their rays to meet ``corr``'s hypotheses' 3D
        points (``model.test_refine=depth``); instances too little of whose surface is seen keep theirs."""
        rows = self.table.index(corr.obj_id)  # feat[..., :3]: the extractor gives_depth_points (checked at __init__)
        N = corr.num_instances
        t, _ = refine_depth_along_ray(est.R, est.t, self.refine_points[rows], self.table.diameter[rows], corr.K,
                                      corr.feat[..., :3].reshape(N, -1, 3), corr.valid.reshape(N, -1),
                                      self.depth_refine["iterations"], self.depth_refine["cells_per_diameter"])
        return PoseEstimate(est.R, t.to(est.t.dtype), est.valid, est.score)

    def refine_on_surface(self, est: PoseEstimate, corr: Correspondences) -> PoseEstimate:
        """``est`` refined by ICP against ``corr.surface``, the dense camera-frame points of each
        RoI inside its predicted ``mask`` (``model.test_refine=icp``); an instance whose refined
        pose does not fit that surface clearly better (``accept_ratio``) keeps its own."""
        if corr.surface is None:
            raise ValueError(f"model.test_refine=icp aligns the model with the RoI's dense depth points (Correspondences.surface), "
                             f"and {type(self.extractor).__name__} gave none; use model.test_refine=none")
        rows = self.table.index(corr.obj_id)
        N = corr.num_instances
        icp = self.icp_refine
        R, t, _ = refine_icp(est.R, est.t, self.refine_points[rows], corr.surface.flatten(2).transpose(1, 2),
                             corr.mask.reshape(N, -1), icp["iterations"], icp["trim"], icp["accept_ratio"], icp["max_points"],
                             starts=icp["starts"], start_angle=icp["start_angle"])
        return PoseEstimate(R, t, est.valid, est.score)

    @property
    def trains(self) -> bool:
        return any(p.requires_grad for p in self.parameters())

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        """The pose metrics, ``val/depth_abs_rel`` (mean |d - d_gt| / d_gt of the DRN depth
        where both are known) and ``val/depth_abs_rel_obj`` (the same on the objects' visible
        pixels, the ones the pose reads), from one pass of the full-image network, and the extractor's
        ``keypoint_diagnostics`` on the GT RoIs (``val/kp_vs_centre``, ``val/loss_kp_dist``) with,
        for DGECN's, its ``roi_depth_diagnostics`` (``val/roi_depth_abs_rel``: the hypotheses' depth
        on the objects' visible cells; ``val/roi_depth_abs_rel_drn``: the DRN's there, with
        ``extractor.roi_depth=refine``)."""
        self._check_batch(batch)
        image_out = self.extractor.forward_image(batch)
        targets = pose_targets(batch)
        if "depth" in image_out and batch["has_depth"].any():
            gt = batch["depth"]
            m = known_gt_depth(batch) & (image_out["depth"] > 0)
            rel = (image_out["depth"] - gt).abs() / gt.clamp_min(1e-6)
            if m.any():
                self.log("val/depth_abs_rel", rel[m].mean(), batch_size=int(targets.obj_id.shape[0]))
            on_object = m & ((batch["seg"] > 0) & batch["has_seg"].view(-1, 1, 1))[:, None]
            if on_object.any():  # where the pose reads it: the objects' visible pixels
                self.log("val/depth_abs_rel_obj", rel[on_object].mean(), batch_size=int(targets.obj_id.shape[0]))
        self._update(self.val_metrics, self.estimate(batch, image_out), targets)
        if getattr(self.extractor, "keypoint_cells", False):  # L_k and kp_vs_centre on the GT RoIs (no zoom-in jitter)
            rois = self.extractor.gt_rois(batch)
            out = {"image": image_out, "rois": rois, "roi": self.extractor.forward_rois(batch, image_out, rois)}
            diagnostics = self.extractor.keypoint_diagnostics(out, batch)
            if hasattr(self.extractor, "roi_depth_diagnostics"):
                diagnostics |= self.extractor.roi_depth_diagnostics(out, batch)
            for k, v in diagnostics.items():
                self.log(f"val/{k}", v, batch_size=int(targets.obj_id.shape[0]))

    @staticmethod
    def _check_batch(batch: dict) -> None:
        if "inst" not in batch or "rgb" not in batch:
            raise ValueError("model=dgecn estimates poses from images and needs a BOP datamodule (data=synth|lmo|ycbv); "
                             "a correspondence benchmark (data=sphere) trains a PnP head alone: model=pnp_stage extractor=simulated")

    # ------------------------------------------------------------------ train
    def training_losses(self, batch: dict) -> dict[str, torch.Tensor]:
        self._check_batch(batch)
        out = self.extractor(batch)
        terms = self.extractor.losses(out, batch)
        lam = self.lambdas
        loss = lam["seg"] * terms["loss_seg"] + lam["kp"] * terms["loss_kp"]
        if "loss_depth" in terms:
            loss = loss + lam["depth"] * terms["loss_depth"]
        if "loss_roi_depth" in terms:  # extractor.roi_depth=refine
            loss = loss + lam["roi_depth"] * terms["loss_roi_depth"]
        if getattr(self.extractor, "xyz_head", None) is not None:  # extractor.xyz_aux (GDR-Net's loss_xyz is inside its loss_kp, logged detached)
            loss = loss + lam["xyz"] * terms["loss_xyz"]
        if lam["pose"] > 0 and self.global_step >= self.pose_from_step:
            corr = self.extractor.correspondences(out, batch)
            if not self.pose_grad_x2d:
                corr = dataclasses.replace(corr, x2d=corr.x2d.detach())
            est = self.head(corr)
            terms["loss_pose"] = self.pose_loss(est, pose_targets(batch))
            loss = loss + lam["pose"] * terms["loss_pose"]
        terms["loss"] = loss
        return terms

    # --------------------------------------------------------------- inference
    def correspondences(self, batch: dict) -> Correspondences:
        """The correspondences of the GT instances (one row per ``pose_targets`` row)."""
        return self.extractor.correspondences(self.extractor(batch), batch)

    def predict_instances(self, batch: dict, image_out: dict | None = None) -> tuple[PoseEstimate, dict[str, torch.Tensor]]:
        """One pose per instance the extractor finds (or per GT instance with
        ``test_instances=gt``, per detection with ``file``), and those instances' RoIs
        (``image_index``, ``obj_id``, ``score``, ``roi_center``, ``roi_scale``). No GT pose is
        read. ``image_out``: the full-image outputs when already computed. With
        ``test_instances=pred`` the batch needs only ``rgb`` and ``K`` (``predict.py``)."""
        if self.test_instances != "pred" or "rgb" not in batch or "K" not in batch:
            self._check_batch(batch)
        image_out = self.extractor.forward_image(batch) if image_out is None else image_out
        if self.test_depth == "gt":
            image_out = with_gt_depth(image_out, batch)
        if self.test_instances == "gt":
            rois = self.extractor.gt_rois(batch)
        elif self.test_instances == "file":
            rois = self.extractor.detection_rois(batch)
        else:
            rois = self.extractor.predicted_rois(image_out)
        m = rois["obj_id"].numel()
        if m == 0:
            dev = batch["rgb"].device
            return PoseEstimate(torch.zeros(0, 3, 3, device=dev), torch.zeros(0, 3, device=dev), torch.zeros(0, dtype=torch.bool, device=dev),
                                torch.zeros(0, device=dev)), rois
        out = {"image": image_out, "rois": rois, "roi": self.extractor.forward_rois(batch, image_out, rois)}
        corr = self.extractor.correspondences(out, batch)
        est = self.head(corr)
        est = PoseEstimate(est.R, est.t, est.valid, rois["score"])
        if self.test_refine == "depth":
            est = self.refine_on_depth(est, corr)
        elif self.test_refine == "icp":
            est = self.refine_on_surface(est, corr)
        return est, rois

    def estimate(self, batch: dict, image_out: dict | None = None) -> PoseEstimate:
        """One row per GT instance: the pose of the best-scored instance found of its object in
        its image, or invalid (a failure) when none was found."""
        targets = pose_targets(batch)
        n = targets.obj_id.shape[0]
        dev = targets.R.device
        R = torch.eye(3, device=dev).repeat(n, 1, 1)
        t = torch.zeros(n, 3, device=dev)
        valid = torch.zeros(n, dtype=torch.bool, device=dev)
        score = torch.zeros(n, device=dev)
        est, rois = self.predict_instances(batch, image_out)
        if rois["obj_id"].numel() == 0:  # nothing found in these images: every instance is a failure
            return PoseEstimate(R, t, valid, score)
        row = match_instances(batch["inst_image"], targets.obj_id, rois["image_index"], rois["obj_id"], rois["score"])
        hit = row >= 0
        R[hit], t[hit] = est.R[row[hit]].to(R.dtype), est.t[row[hit]].to(t.dtype)
        valid[hit] = est.valid[row[hit]]
        score[hit] = rois["score"][row[hit]].to(score.dtype)
        return PoseEstimate(R, t, valid, score)
