"""Farthest point sampling (PVNet's keypoint selection)."""

from __future__ import annotations

from typing import Literal

import torch

__all__ = ["farthest_point_sampling"]


def farthest_point_sampling(
    points: torch.Tensor,
    n: int,
    start: Literal["center", "first", "random"] = "center",
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Greedy farthest point sampling.

    Args:
        points: ``(N, 3)`` metres, e.g. model surface points.
        n: number of points to select, ``1 <= n <= N``.
        start: ``"center"``: the selection is seeded with the centroid of ``points`` (not
            returned, as in PVNet, so the first returned point is the one farthest from the
            centre); ``"first"``: starts with ``points[0]``; ``"random"``: a random point drawn
            with ``generator``.
        generator: random generator for ``start="random"``.

    Returns:
        ``(n, 3)`` selected points, in selection order (deterministic for a fixed input).
    """
    if points.dim() != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {tuple(points.shape)}")
    N = points.shape[0]
    if not 1 <= n <= N:
        raise ValueError(f"n must be in [1, {N}] (number of points), got {n}")
    idx = torch.empty(n, dtype=torch.long, device=points.device)
    if start == "center":
        dist = (points - points.mean(0)).pow(2).sum(-1)
        first = 0
    elif start in ("first", "random"):
        i0 = 0 if start == "first" else int(torch.randint(N, (1,), generator=generator))
        idx[0] = i0
        dist = (points - points[i0]).pow(2).sum(-1)
        first = 1
    else:
        raise ValueError(f"start must be 'center', 'first' or 'random', got {start!r}")
    for k in range(first, n):
        i = int(dist.argmax())
        idx[k] = i
        dist = torch.minimum(dist, (points - points[i]).pow(2).sum(-1))
    return points[idx]
