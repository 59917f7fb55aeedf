"""TensorBoard pose overlays: hypotheses, GT and predicted keypoints on the instance's image."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch
from lightning import Callback, LightningModule, Trainer

from dgecn.geometry import project, transform
from dgecn.modules import pose_targets

__all__ = ["PoseImageLogger", "draw_pose_overlay"]

# BGR-free: images are RGB uint8 throughout
GT_COLOUR = (0, 220, 0)
PRED_COLOUR = (230, 30, 30)
INLIER_COLOUR = (40, 120, 255)
OUTLIER_COLOUR = (160, 160, 160)


def _edges(n: int) -> list[tuple[int, int]]:
    """Cube edges for the 8 sphere-benchmark corners (ordered x, y, z in {-,+}); else none."""
    if n != 8:
        return []
    return [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]


def draw_pose_overlay(
    image: np.ndarray,
    x2d: np.ndarray,
    kp_gt: np.ndarray,
    kp_pred: np.ndarray | None,
    inlier: np.ndarray | None = None,
) -> np.ndarray:
    """Draw on a copy of ``image``.

    Args:
        image: ``(H, W, 3)`` float in [0, 1] or uint8.
        x2d: ``(G, M, 2)`` hypotheses, pixels.
        kp_gt: ``(G, 2)`` GT keypoint projections; kp_pred: ``(G, 2)`` predicted, or ``None``.
        inlier: ``(G, M)`` bool, colours inliers and outliers differently when given.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    img = image if image.dtype == np.uint8 else (np.clip(image, 0, 1) * 255).astype(np.uint8)
    img = np.ascontiguousarray(img.copy())
    H, W = img.shape[:2]
    pts = x2d.reshape(-1, 2)
    colours = np.full((len(pts), 3), INLIER_COLOUR)
    if inlier is not None:
        colours[~inlier.reshape(-1)] = OUTLIER_COLOUR
    for (u, v), c in zip(np.round(pts).astype(int), colours):
        if 0 <= u < W and 0 <= v < H:
            cv2.circle(img, (int(u), int(v)), 1, tuple(int(x) for x in c), -1)

    def skeleton(kp: np.ndarray, colour: tuple[int, int, int]) -> None:
        q = np.round(kp).astype(int)
        for i, j in _edges(len(q)):
            cv2.line(img, tuple(map(int, q[i])), tuple(map(int, q[j])), colour, 1, cv2.LINE_AA)
        for p in q:
            cv2.circle(img, tuple(map(int, p)), 4, colour, -1, cv2.LINE_AA)

    skeleton(kp_gt, GT_COLOUR)
    if kp_pred is not None:
        skeleton(kp_pred, PRED_COLOUR)
    return img


class PoseImageLogger(Callback):
    """Every ``every_n_epochs`` validation epochs, logs ``num_images`` overlays of the first
    validation batch to every logger with an ``add_image`` (TensorBoard) as ``val/pose/<i>``.

    The image comes from ``batch["image"]`` when the batch has one, else from the datamodule's
    ``render_image(R_gt, t_gt)`` (the sphere benchmark), else a black canvas of the camera's size.
    Keypoints are the object's ``ObjectModel.keypoints`` (or ``points``) under the GT and the
    predicted pose.
    """

    def __init__(self, every_n_epochs: int = 1, num_images: int = 4) -> None:
        if every_n_epochs < 1 or num_images < 1:
            raise ValueError("PoseImageLogger: every_n_epochs and num_images must be >= 1")
        self.every_n_epochs, self.num_images = every_n_epochs, num_images

    def _background(self, trainer: Trainer, batch: dict, i: int) -> np.ndarray:
        if "image" in batch:
            return batch["image"][i].detach().permute(1, 2, 0).float().cpu().numpy()
        if "inst_image" in batch:  # BOP batches: instance i lives in image inst_image[i]
            return batch["rgb"][batch["inst_image"][i]].detach().permute(1, 2, 0).float().cpu().numpy()
        dm = getattr(trainer, "datamodule", None)
        if dm is not None and hasattr(dm, "render_image"):
            targets = pose_targets(batch)
            return dm.render_image(targets.R[i], targets.t[i])
        K = pose_targets(batch).K[i]
        return np.zeros((int(round(2 * K[1, 2].item())), int(round(2 * K[0, 2].item())), 3), dtype=np.float32)

    @torch.no_grad()
    def on_validation_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: dict, batch_idx: int, dataloader_idx: int = 0
    ) -> None:
        if batch_idx != 0 or trainer.sanity_checking or trainer.current_epoch % self.every_n_epochs:
            return
        loggers = [lg for lg in trainer.loggers if hasattr(getattr(lg, "experiment", None), "add_image")]
        if not loggers:
            return
        corr = pl_module.correspondences(batch)
        est = pl_module.estimate(batch)
        targets = pose_targets(batch)
        for i in range(min(self.num_images, corr.num_instances)):
            obj = pl_module.objects[int(corr.obj_id[i])]
            kp3d = (obj.keypoints if obj.keypoints is not None else obj.points).to(corr.K)
            kp_gt = project(transform(kp3d, targets.R[i], targets.t[i]), corr.K[i])
            kp_pred = project(transform(kp3d, est.R[i].to(kp3d), est.t[i].to(kp3d)), corr.K[i]) if est.valid[i] else None
            inlier = corr.inlier[i].cpu().numpy() if corr.inlier is not None else None
            img = draw_pose_overlay(
                self._background(trainer, batch, i),
                corr.x2d[i].cpu().numpy(),
                kp_gt.cpu().numpy(),
                None if kp_pred is None else kp_pred.cpu().numpy(),
                inlier,
            )
            for lg in loggers:
                lg.experiment.add_image(f"val/pose/{i}", img, trainer.global_step, dataformats="HWC")
