"""K-NN feature aggregation (KFA, paper section 3.1).

Our reading (the authors' release has no KFA): for each pixel p_i of the RoI, its k nearest
neighbours in the point cloud back-projected from the (predicted, DRN-refined) depth of the
RoI; a shared MLP on each neighbour's position relative to p_i and on the two depths, then a
max over the neighbours, gives the local feature G_l of p_i. Positions are in units of
``scale`` metres and depths relative to the RoI's median depth, so the features do not depend
on how far the object is. Pixels without depth get G_l = 0 and are never neighbours.

The neighbour search (``knn_indices``) is exhaustive over the RoI; given the RoI grid's
intrinsics it first looks in a window of cells around each pixel and keeps that answer
wherever no point outside the window can be nearer (a bound from the rays' angles), so the
neighbours are the same and most of the RoI x RoI distances are never computed.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["KNNFeatureAggregation", "knn_indices"]

_FAR = 1.0e4  # metres: where pixels without depth are put, so that they are never a valid pixel's neighbours
_CHUNK = 512  # pixels searched exhaustively at a time ((512, P, 3) differences)


def _exhaustive_knn(far: torch.Tensor, k: int) -> torch.Tensor:
    """``far (n, P, 3)`` -> ``(n, P, k)``: each point's ``k`` nearest (itself first), by ``cdist``."""
    return torch.cdist(far, far).topk(k, dim=-1, largest=False).indices


def knn_indices(points: torch.Tensor, valid: torch.Tensor, k: int, K: torch.Tensor | None = None, window: int = 3) -> torch.Tensor:
    """The ``k`` nearest valid points of each pixel of a point map, itself included.

    Args:
        points: ``(n, 3, R, R)`` camera-frame points, metres (``depth x K^-1 (u, v, 1)``).
        valid: ``(n, R, R)`` bool, pixels with depth (the others are never neighbours).
        k: neighbours per pixel (at most ``R x R``).
        K: ``(n, 3, 3)`` the intrinsics of the ``points`` grid, or ``None`` for the exhaustive
            search alone.
        window: with ``K``, the half-width (cells) of the window searched first.

    Returns:
        ``(n, R x R, k)`` flat pixel indices, nearest first. A pixel without depth gets
        arbitrary ones (callers mask it).

    With ``K`` the window's ``k`` nearest are kept for pixel ``i`` wherever the farthest of
    them is no farther than ``z_i (window + 1) / (f_max r_max)``: every point outside the
    window is at least that far from ``p_i`` (``|p_i - p_j| >= |p_i| sin(angle of the rays)``,
    the sine at least the rays' separation on the image plane, ``>= (window + 1) / f_max``,
    over ``|r_i| |r_j|``, with ``r_max`` the longest ray ``K^-1 (u, v, 1)`` of the grid). The
    other pixels (near holes, on steep slopes) are searched over the whole RoI. Both compare
    squared differences of the points, so the sets are the exact k nearest up to float32's
    rounding of the distances; the exhaustive ``cdist`` (``K=None``) computes
    ``|a|^2 + |b|^2 - 2 a.b``, which rounds a near-tie (micrometres apart at 0.6 m) either way.
    """
    n, _, R, _ = points.shape
    P = R * R
    k = min(int(k), P)
    far = torch.where(valid[:, None], points, torch.full_like(points, _FAR))  # (n, 3, R, R)
    if K is None or 2 * window + 1 >= R:
        return _exhaustive_knn(far.flatten(2).transpose(1, 2), k)
    W = 2 * window + 1
    cand = F.unfold(F.pad(far, (window,) * 4, value=_FAR), W).view(n, 3, W * W, P)  # the window's points, kernel rows slowest
    d2 = (cand - far.flatten(2)[:, :, None]).square().sum(1)  # (n, W*W, P)
    d2k, q = d2.topk(k, dim=1, largest=False)  # (n, k, P), nearest first
    offs = torch.arange(W, device=points.device) - window
    dv, du = offs.repeat_interleave(W)[q], offs.repeat(W)[q]  # (n, k, P): the candidates' cell offsets
    pix = torch.arange(P, device=points.device)
    v = (pix // R).view(1, 1, P) + dv
    u = (pix % R).view(1, 1, P) + du
    idx = (v.clamp(0, R - 1) * R + u.clamp(0, R - 1)).transpose(1, 2)  # (n, P, k); a padded candidate only where the window is not enough
    f = torch.maximum(K[:, 0, 0], K[:, 1, 1])  # (n,)
    corners = torch.tensor([[0.0, 0.0, 1.0], [R - 1.0, 0.0, 1.0], [0.0, R - 1.0, 1.0], [R - 1.0, R - 1.0, 1.0]], device=K.device, dtype=K.dtype)
    r_max = (torch.linalg.inv(K) @ corners.T).norm(dim=1).amax(-1)  # (n,): the longest ray of the grid
    bound = points[:, 2].flatten(1) * (window + 1) / (f * r_max)[:, None]  # (n, P) metres
    redo = valid.flatten(1) & (d2k[:, -1] > bound.square())  # (n, P)
    if redo.any():  # the whole RoI for these pixels, by the same direct differences as the window's
        far_flat = far.flatten(2).transpose(1, 2)  # (n, P, 3)
        for rows in redo.nonzero().split(_CHUNK):
            b, i = rows.unbind(1)
            d2 = (far_flat[b] - far_flat[b, i][:, None]).square().sum(-1)  # (m, P)
            idx[b, i] = d2.topk(k, dim=-1, largest=False).indices
    return idx


class KNNFeatureAggregation(nn.Module):
    """``forward(points (n, 3, R, R) metres, valid (n, R, R), K (n, 3, 3) | None) -> G_l (n, channels, R, R)``.

    Args:
        k: neighbours per pixel; channels: output width; hidden: MLP width;
        scale: metres per unit of the relative positions;
        window: half-width (cells) of the window ``knn_indices`` searches first when ``forward``
            is given the grid's ``K``; ``None`` = the exhaustive search always (the same
            neighbours, slower).
    """

    def __init__(self, k: int = 8, channels: int = 32, hidden: int = 32, scale: float = 0.05, window: int | None = 3) -> None:
        super().__init__()
        if k < 1:
            raise ValueError(f"extractor.kfa.k must be >= 1, got {k}")
        if window is not None and int(window) < 1:
            raise ValueError(f"extractor.kfa.window must be >= 1 cells or null (the exhaustive neighbour search), got {window}")
        self.k, self.scale, self.channels = int(k), float(scale), int(channels)
        self.window = None if window is None else int(window)
        self.mlp = nn.Sequential(
            nn.Conv2d(5, hidden, 1), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, 1), nn.BatchNorm2d(channels), nn.ReLU(inplace=True),
        )

    def forward(self, points: torch.Tensor, valid: torch.Tensor, K: torch.Tensor | None = None) -> torch.Tensor:
        n, _, R, _ = points.shape
        P = R * R
        pts = points.flatten(2).transpose(1, 2)  # (n, P, 3)
        ok = valid.flatten(1)  # (n, P)
        k = min(self.k, P)
        with torch.no_grad():
            idx = knn_indices(points, valid, k, K if self.window is not None else None, self.window or 1)  # (n, P, k)
            nbr_ok = torch.gather(ok, 1, idx.flatten(1)).view(n, P, k) & ok[:, :, None]
        nbr = torch.gather(pts, 1, idx.flatten(1)[..., None].expand(n, P * k, 3)).view(n, P, k, 3)  # (n, P, k, 3)
        z = pts[..., 2]
        zmed = torch.stack([zi[oi].median() if oi.any() else zi.new_tensor(1.0) for zi, oi in zip(z, ok)])  # (n,)
        rel = (nbr - pts[:, :, None]) / self.scale  # (n, P, k, 3)
        dz_j = (nbr[..., 2] - zmed[:, None, None]) / self.scale
        dz_i = ((z - zmed[:, None]) / self.scale)[:, :, None].expand(n, P, k)
        x = torch.cat((rel, dz_j[..., None], dz_i[..., None]), -1) * nbr_ok[..., None]  # (n, P, k, 5)
        f = self.mlp(x.permute(0, 3, 1, 2))  # (n, C, P, k)
        f = (f * nbr_ok[:, None]).max(-1).values  # f >= 0 (ReLU): a pixel without valid neighbours gets 0
        return f.reshape(n, self.channels, R, R)
