"""``PnPStage``: trains a learned PnP head on correspondences with L_p, evaluates any head."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

from ..extractors.base import Correspondences
from ..losses import reprojection_loss
from ..objects import ObjectModel
from ..pnp.base import PnPHead, PoseEstimate
from .base import PoseModule, build_part, check_head_reads_extractor, pose_targets

__all__ = ["PnPStage"]


class PnPStage(PoseModule):
    """PnP stage: a head on the correspondences of an extractor, trained with L_p.

    The correspondences come from ``batch["corr"]`` when the batch carries them (a
    correspondence benchmark: the sphere), else from ``extractor`` (``extractor=simulated``, or
    any extractor, which this stage never trains: it runs in eval mode without gradients).

    Training minimises the pose loss L_p (mean distance of the object's loss points, for the
    sphere benchmark its 8 keypoints; symmetry-aware when the objects have symmetries).
    Validation logs ``val/loss_pose`` (differentiable heads) and the ``PoseModule`` metrics.

    Args:
        head: a PnP head.
        extractor: the correspondence extractor for BOP batches, or ``None``.
        objects: ``obj_id -> ObjectModel`` of the dataset.
        reproj_weight: weight of the reprojection loss (mean pixel distance of the loss points
            projected with the estimated and the GT pose, BPnP's keypoint loss) added to L_p;
            it is logged as ``train/loss_reproj`` whatever its weight.
        **base: ``PoseModule`` arguments (optimizer, scheduler, loss_num_points, ...).
    """

    def __init__(
        self, head: PnPHead, objects: Mapping[int, ObjectModel], extractor: nn.Module | None = None, reproj_weight: float = 0.0, **base
    ) -> None:
        super().__init__(objects, **base)
        # the parts and the optimizer/scheduler partials stay out of the checkpoint so it loads with weights_only
        self.save_plain_hyperparameters(ignore=["extractor", "head", "objects", "optimizer", "scheduler"])
        if reproj_weight < 0:
            raise ValueError(f"model.reproj_weight must be >= 0, got {reproj_weight}")
        self.head = head
        self.extractor = build_part(extractor, self.objects)
        check_head_reads_extractor(self.extractor, head)
        if self.extractor is not None:  # never trained here: a checkpoint's (model.init_from.extractor) or the simulator
            self.extractor.requires_grad_(False)
        self.freeze(self.freeze_names)
        self.reproj_weight = reproj_weight

    @property
    def trains(self) -> bool:
        """Whether fitting changes anything: the head has trainable weights."""
        return any(p.requires_grad for p in self.head.parameters())

    def correspondences(self, batch: dict) -> Correspondences:
        if "corr" in batch:
            return batch["corr"]
        if self.extractor is None:
            raise ValueError("this batch carries no correspondences and model.extractor is null: set extractor=simulated (or another extractor)")
        # a frozen network runs in eval mode; one without weights (simulated) follows the stage,
        # so training draws fresh hypotheses and validation/test fixed ones
        self.extractor.train(self.training and not any(True for _ in self.extractor.parameters()))
        with torch.no_grad():
            return self.extractor.correspondences(self.extractor(batch), batch)

    def forward(self, corr: Correspondences) -> PoseEstimate:
        return self.head(corr)

    def estimate(self, batch: dict) -> PoseEstimate:
        return self(self.correspondences(batch))

    def training_losses(self, batch: dict) -> dict[str, torch.Tensor]:
        est = self.estimate(batch)
        targets = pose_targets(batch)
        loss_pose = self.pose_loss(est, targets)
        pts = self.table.points[self.table.index(targets.obj_id)]
        loss_reproj = reprojection_loss(est.R, est.t, targets.R, targets.t, pts, targets.K).mean()
        loss = loss_pose + self.reproj_weight * loss_reproj if self.reproj_weight > 0 else loss_pose
        return {"loss_pose": loss_pose, "loss_reproj": loss_reproj, "loss": loss}

    def validation_losses(self, batch: dict, est: PoseEstimate) -> dict[str, torch.Tensor]:
        return {"loss_pose": self.pose_loss(est, pose_targets(batch))} if self.head.differentiable else {}
