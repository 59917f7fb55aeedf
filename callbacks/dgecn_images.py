"""TensorBoard panels of the image network: input, predicted depth, DRN uncertainty, segmentation."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch
from lightning import Callback, LightningModule, Trainer

__all__ = ["DGECNImageLogger", "dgecn_panel"]


def _colour_labels(label: np.ndarray) -> np.ndarray:
    """``(H, W)`` class ids -> ``(H, W, 3)`` uint8, background black, a fixed colour per class."""
    rng = np.random.default_rng(7)
    lut = rng.integers(60, 256, (int(label.max()) + 1, 3)).astype(np.uint8)
    lut[0] = 0
    return lut[label]


def dgecn_panel(rgb: np.ndarray, depth: np.ndarray, uncertain: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """A 2 x 2 panel ``(2H, 2W, 3)`` uint8: input | depth (inverse depth, turbo colours; removed
    pixels black) over DRN-uncertain pixels (white) | segmentation (arg-max class, upsampled).

    Args: rgb ``(H, W, 3)`` in [0, 1]; depth ``(H, W)`` metres (0 = removed); uncertain
    ``(H, W)`` bool; seg ``(h, w)`` class ids at any resolution.
    """
    H, W = depth.shape
    img = np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0)
    lo, hi = (np.percentile(inv[depth > 0], [2, 98]) if (depth > 0).any() else (0.0, 1.0))
    norm = np.clip((inv - lo) / max(hi - lo, 1e-9), 0, 1)
    dcol = cv2.cvtColor(cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    dcol[depth <= 0] = 0
    unc = np.repeat((uncertain.astype(np.uint8) * 255)[..., None], 3, -1)
    segc = cv2.resize(_colour_labels(seg), (W, H), interpolation=cv2.INTER_NEAREST)
    return np.concatenate((np.concatenate((img, dcol), 1), np.concatenate((unc, segc), 1)), 0)


class DGECNImageLogger(Callback):
    """Every ``every_n_epochs`` validation epochs, logs ``dgecn_panel`` of the first
    ``num_images`` images of the first validation batch as ``val/dgecn/<i>`` to every logger
    with an ``add_image`` (TensorBoard). Modules without an image extractor are skipped."""

    def __init__(self, every_n_epochs: int = 1, num_images: int = 2) -> None:
        if every_n_epochs < 1 or num_images < 1:
            raise ValueError("DGECNImageLogger: every_n_epochs and num_images must be >= 1")
        self.every_n_epochs, self.num_images = every_n_epochs, num_images

    @torch.no_grad()
    def on_validation_batch_end(
        self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: dict, batch_idx: int, dataloader_idx: int = 0
    ) -> None:
        ext = getattr(pl_module, "extractor", None)
        if batch_idx != 0 or trainer.sanity_checking or trainer.current_epoch % self.every_n_epochs or not hasattr(ext, "forward_image"):
            return
        loggers = [lg for lg in trainer.loggers if hasattr(getattr(lg, "experiment", None), "add_image")]
        if not loggers or "rgb" not in batch:
            return
        out = ext.forward_image(batch)
        seg = out["seg_logits"].argmax(1).cpu().numpy()
        B, _, H, W = batch["rgb"].shape
        for i in range(min(self.num_images, B)):
            depth = out["depth"][i, 0].float().cpu().numpy() if "depth" in out else np.zeros((H, W))
            unc = out["uncertain"][i, 0].cpu().numpy() if "uncertain" in out else np.zeros((H, W), bool)
            panel = dgecn_panel(batch["rgb"][i].permute(1, 2, 0).float().cpu().numpy(), depth, unc, seg[i])
            for lg in loggers:
                lg.experiment.add_image(f"val/dgecn/{i}", panel, trainer.global_step, dataformats="HWC")
