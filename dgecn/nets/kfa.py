"""K-NN feature aggregation (KFA, paper section 3.1).

Our reading (the authors' release has no KFA): for each pixel p_i of the RoI, its k nearest
neighbours in the point cloud back-projected from the (predicted, DRN-refined) depth of the
RoI; a shared MLP on each neighbour's position relative to p_i and on the two depths, then a
max over the neighbours, gives the local feature G_l of p_i. Positions are in units of
``scale`` metres and depths relative to the RoI's median depth, so the features do not depend
on how far the object is. Pixels without depth get G_l = 0 and are never neighbours.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["KNNFeatureAggregation"]


class KNNFeatureAggregation(nn.Module):
    """``forward(points (n, 3, R, R) metres, valid (n, R, R)) -> G_l (n, channels, R, R)``.

    Args:
        k: neighbours per pixel; channels: output width; hidden: MLP width;
        scale: metres per unit of the relative positions.
    """

    def __init__(self, k: int = 8, channels: int = 32, hidden: int = 32, scale: float = 0.05) -> None:
        super().__init__()
        if k < 1:
            raise ValueError(f"extractor.kfa.k must be >= 1, got {k}")
        self.k, self.scale, self.channels = int(k), float(scale), int(channels)
        self.mlp = nn.Sequential(
            nn.Conv2d(5, hidden, 1), nn.BatchNorm2d(hidden), nn.ReLU(inplace=True),
            nn.Conv2d(hidden, channels, 1), nn.BatchNorm2d(channels), nn.ReLU(inplace=True),
        )

    def forward(self, points: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        n, _, R, _ = points.shape
        P = R * R
        pts = points.flatten(2).transpose(1, 2)  # (n, P, 3)
        ok = valid.flatten(1)  # (n, P)
        k = min(self.k, P)
        with torch.no_grad():  # pixels without depth are moved far away instead of masking the (n, P, P) distances
            far = torch.where(ok[..., None], pts, torch.full_like(pts, 1.0e4))
            idx = torch.cdist(far, far).topk(k, dim=-1, largest=False).indices  # (n, P, k)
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
