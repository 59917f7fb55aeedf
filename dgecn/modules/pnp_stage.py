"""``PnPStage``: trains a learned PnP head on correspondences with L_p, evaluates any head."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
from lightning import LightningModule
from torch import nn

from ..extractors.base import Correspondences
from ..geometry import project, transform
from ..losses import point_matching_loss
from ..metrics import PoseMetrics
from ..objects import ObjectModel, ObjectTable
from ..pnp.base import PnPHead, PoseEstimate

__all__ = ["PnPStage"]


class PnPStage(LightningModule):
    """PnP stage on batches ``{"corr": Correspondences, "R_gt", "t_gt", ...}``.

    Training minimises the pose loss L_p (mean distance of the object's loss points, for the
    sphere benchmark its 8 keypoints; symmetry-aware when the objects have symmetries).
    Validation logs ``val/loss_pose``, ``val/add_mean`` (metres), ``val/add_recall_0.1d`` and
    ``val/rep_recall_5px`` (percent). Test accumulates one ``PoseMetrics`` per test dataloader
    (the datamodule's ``test_conditions``) and stores the per-condition summary in
    ``self.test_summary``.

    Args:
        head: a PnP head.
        objects: ``obj_id -> ObjectModel`` of the dataset.
        optimizer: partial optimizer (``_partial_: true``), called with the parameters.
        scheduler: partial LR scheduler, called with the optimizer, or ``None``.
        loss_num_points: at most this many model points per object in L_p.
        symmetric_loss: minimise L_p over the objects' symmetries.
        reproj_weight: weight of the reprojection loss (mean pixel distance of the loss points
            projected with the estimated and the GT pose, BPnP's keypoint loss) added to L_p;
            it is logged as ``train/loss_reproj`` whatever its weight.
    """

    def __init__(
        self,
        head: PnPHead,
        objects: Mapping[int, ObjectModel],
        optimizer: Callable[..., torch.optim.Optimizer] | None = None,
        scheduler: Callable[..., Any] | None = None,
        loss_num_points: int = 500,
        symmetric_loss: bool = True,
        reproj_weight: float = 0.0,
    ) -> None:
        super().__init__()
        # the optimizer/scheduler partials stay out of the checkpoint so it loads with weights_only
        self.save_hyperparameters(ignore=["head", "objects", "optimizer", "scheduler"], logger=False)
        self.head = head
        self.objects = dict(objects)
        self.table = ObjectTable(self.objects, loss_num_points)
        self.optimizer_factory, self.scheduler_factory = optimizer, scheduler
        self.symmetric_loss = symmetric_loss
        if reproj_weight < 0:
            raise ValueError(f"model.reproj_weight must be >= 0, got {reproj_weight}")
        self.reproj_weight = reproj_weight
        self.val_metrics = PoseMetrics(self.objects)
        self.test_metrics = nn.ModuleList()
        self.test_conditions: list[dict] = []
        self.test_summary: dict = {}

    @property
    def trains(self) -> bool:
        """Whether fitting changes anything: the head has trainable weights."""
        return self.head.has_weights

    # ------------------------------------------------------------------ core
    def forward(self, corr: Correspondences) -> PoseEstimate:
        return self.head(corr)

    def pose_loss(self, est: PoseEstimate, batch: dict) -> torch.Tensor:
        rows = self.table.index(batch["corr"].obj_id)
        sym = self.symmetric_loss and self.table.has_symmetries
        per_inst = point_matching_loss(
            est.R, est.t, batch["R_gt"], batch["t_gt"], self.table.points[rows],
            self.table.sym_R[rows] if sym else None, self.table.sym_t[rows] if sym else None,
        )
        return per_inst.mean()

    def reprojection_loss(self, est: PoseEstimate, batch: dict) -> torch.Tensor:
        """Mean pixel distance of the loss points under the estimated and the GT pose."""
        corr = batch["corr"]
        pts = self.table.points[self.table.index(corr.obj_id)]
        uv = project(transform(pts, est.R, est.t), corr.K)
        uv_gt = project(transform(pts, batch["R_gt"], batch["t_gt"]), corr.K)
        return (uv - uv_gt).norm(dim=-1).mean(-1).mean()

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        est = self(batch["corr"])
        loss_pose = self.pose_loss(est, batch)
        loss_reproj = self.reprojection_loss(est, batch)
        loss = loss_pose + self.reproj_weight * loss_reproj if self.reproj_weight > 0 else loss_pose
        bs = batch["corr"].num_instances
        self.log("train/loss_pose", loss_pose, prog_bar=False, batch_size=bs)
        self.log("train/loss_reproj", loss_reproj.detach(), prog_bar=False, batch_size=bs)
        self.log("train/loss", loss, prog_bar=True, batch_size=bs)
        return loss

    def _update(self, metric: PoseMetrics, est: PoseEstimate, batch: dict) -> None:
        corr = batch["corr"]
        metric.update(corr.obj_id, est.R.detach(), est.t.detach(), batch["R_gt"], batch["t_gt"], corr.K, est.valid)

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        est = self(batch["corr"])
        if self.head.differentiable:
            self.log("val/loss_pose", self.pose_loss(est, batch), batch_size=batch["corr"].num_instances)
        self._update(self.val_metrics, est, batch)

    def on_validation_epoch_end(self) -> None:
        m = self.val_metrics.compute()
        self.val_metrics.reset()
        if not m["mean"]:
            return
        self.log("val/add_mean", m["add_mean"], prog_bar=True)
        self.log("val/add_recall_0.1d", m["mean"]["ad_0.1d"], prog_bar=True)
        self.log("val/rep_recall_5px", m["mean"]["rep_5px"])

    # ------------------------------------------------------------------ test
    def on_test_start(self) -> None:
        dm = getattr(self.trainer, "datamodule", None)
        conditions = list(getattr(dm, "test_conditions", None) or [{}])
        self.test_conditions = conditions
        self.test_metrics = nn.ModuleList([PoseMetrics(self.objects) for _ in conditions]).to(self.device)

    def test_step(self, batch: dict, batch_idx: int, dataloader_idx: int = 0) -> None:
        self._update(self.test_metrics[dataloader_idx], self(batch["corr"]), batch)

    def on_test_epoch_end(self) -> None:
        rows = []
        for cond, metric in zip(self.test_conditions, self.test_metrics):
            m = metric.compute()
            if not m["mean"]:
                continue
            row = {
                **cond,
                "add_mean": m["add_mean"],
                "add_recall_0.1d": m["mean"]["ad_0.1d"],
                "rep_recall_5px": m["mean"]["rep_5px"],
                "n": m["mean"]["n"],
                "n_invalid": m["n_invalid"],
            }
            rows.append(row)
            tag = "_".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}" for k, v in cond.items()) or "all"
            for k in ("add_mean", "add_recall_0.1d", "rep_recall_5px"):
                self.log(f"test/{tag}/{k}", row[k], add_dataloader_idx=False)
            metric.reset()
        self.test_summary = {"per_condition": rows}

    # ------------------------------------------------------------- optimiser
    def configure_optimizers(self):
        params = [p for p in self.parameters() if p.requires_grad]
        if not params:
            return None
        if self.optimizer_factory is None:
            raise ValueError("model.optimizer is not set: PnPStage needs a (partial) optimizer to train a head with weights")
        opt = self.optimizer_factory(params=params)
        if self.scheduler_factory is None:
            return opt
        return {"optimizer": opt, "lr_scheduler": {"scheduler": self.scheduler_factory(optimizer=opt), "interval": "epoch"}}
