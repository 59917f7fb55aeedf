"""Building blocks the learned PnP heads share: LayerNorm MLPs and masked pooling."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["masked_max", "masked_pool", "mlp"]


def mlp(dims: Sequence[int], last_activation: bool = True, norm: bool = False) -> nn.Sequential:
    """``Linear [-> LayerNorm] -> ReLU`` stack through ``dims`` (the last activation only if
    ``last_activation``). LayerNorm normalises each point's features on its own, so padding
    and the other hypotheses of a group never influence a hypothesis (unlike BatchNorm)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(dims) - 2:
            if norm:
                layers.append(nn.LayerNorm(b))
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def masked_max(f: torch.Tensor, valid: torch.Tensor, dim: int) -> torch.Tensor:
    """Max of ``f (..., S, C)`` over ``dim`` where ``valid``; sets with no valid member give 0."""
    if bool(valid.all()):
        return f.max(dim).values
    mx = f.masked_fill(~valid[..., None], float("-inf")).max(dim).values
    return torch.where(torch.isfinite(mx), mx, torch.zeros_like(mx))


def masked_pool(f: torch.Tensor, valid: torch.Tensor, dim: int, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Max and (weighted) mean of ``f`` over ``dim`` where ``valid``, concatenated.

    Args:
        f: ``(..., S, C)`` with ``S`` at ``dim``; valid: bool of ``f.shape[:-1]``;
        weight: optional non-negative weights of the mean, shape of ``valid``.

    Returns:
        ``(..., 2C)``; sets with no valid member pool to 0.
    """
    dim = dim % f.dim()
    mx = masked_max(f, valid, dim)
    w = valid.to(f.dtype) if weight is None else weight.to(f.dtype) * valid
    w = w / w.sum(dim, keepdim=True).clamp_min(1e-12)
    mean = (f * w[..., None]).sum(dim)
    return torch.cat((mx, mean), -1)
