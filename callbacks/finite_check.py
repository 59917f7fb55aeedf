"""Never write a checkpoint with NaN/Inf weights; stop on a non-finite loss that reaches the
optimiser (``PoseModule`` itself skips and counts such steps, so for it this is a second guard)."""

from __future__ import annotations

from typing import Any

import torch
from lightning import Callback, LightningModule, Trainer


class FiniteCheck(Callback):
    """Raises ``FloatingPointError`` naming the step (or parameter) that went non-finite."""

    def on_train_batch_end(self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any, batch_idx: int) -> None:
        loss = outputs["loss"] if isinstance(outputs, dict) else outputs
        if isinstance(loss, torch.Tensor) and not torch.isfinite(loss).all():
            raise FloatingPointError(
                f"non-finite training loss {loss.item()} at epoch {trainer.current_epoch}, step {trainer.global_step} "
                f"(batch {batch_idx}); stopping before it reaches a checkpoint. Try a lower model.optimizer.lr "
                "or trainer.gradient_clip_val."
            )

    def on_save_checkpoint(self, trainer: Trainer, pl_module: LightningModule, checkpoint: dict) -> None:
        for name, p in pl_module.named_parameters():
            if not torch.isfinite(p).all():
                raise FloatingPointError(f"parameter {name} is non-finite; refusing to write a checkpoint")
