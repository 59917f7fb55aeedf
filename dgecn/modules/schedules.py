"""Learning-rate schedules stepped per optimiser step."""

from __future__ import annotations

import math

import torch

__all__ = ["warmup_cosine"]


def warmup_cosine(optimizer: torch.optim.Optimizer, total_steps: int, warmup: float = 0.05, floor: float = 0.01) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up over ``warmup x total_steps`` steps, then a cosine from the base LR down to
    ``floor x`` the base LR at ``total_steps`` (and held there).

    ``PoseModule`` passes ``total_steps`` (the trainer's estimated stepping batches) when the
    config sets ``scheduler_interval: step``.
    """
    if total_steps < 1 or not 0 <= warmup < 1 or not 0 <= floor <= 1:
        raise ValueError(f"warmup_cosine: need total_steps >= 1, 0 <= warmup < 1, 0 <= floor <= 1; got {total_steps}, {warmup}, {floor}")
    n_warm = int(warmup * total_steps)

    def factor(step: int) -> float:
        if step < n_warm:
            return (step + 1) / n_warm
        p = min(1.0, (step - n_warm) / max(1, total_steps - n_warm))
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * p))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
