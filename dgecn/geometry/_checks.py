"""Shape checks shared by the geometry functions (clear errors naming the argument)."""

from __future__ import annotations

import torch


def check_last_dims(name: str, x: torch.Tensor, dims: tuple[int, ...]) -> None:
    """Raise ``ValueError`` unless ``x.shape[-len(dims):] == dims``."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() < len(dims) or tuple(x.shape[-len(dims):]) != dims:
        want = "(*, " + ", ".join(str(d) for d in dims) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
