"""DG-PnP: the Dynamic Graph PnP of DGECN (paper section 3.3).

Each keypoint's hypothesis cluster is a graph. Edge convolution (DGCNN's asymmetric edge
function) ``g(f_i, f_j) = ReLU(alpha (f_i - f_j) + beta f_i)`` is aggregated over the k nearest
neighbours with weights ``lambda_j`` from the 2D distance between the hypotheses (paper eq. 2);
the first graph is built on the 2D positions, the second on the first layer's features (the
"dynamic graph"). Point features go through a 1x1 layer to 512 channels and are pooled per
cluster (max + mean); each cluster is combined with its keypoint's 3D model coordinates and the
clusters are pooled over keypoints, so the head is invariant to the order of hypotheses and of
keypoints; an MLP (512-256) gives an allocentric 6D rotation and a SITE translation.

Capacity follows the authors' released ``DG_PnP`` (EdgeConv 6->32 and 64->64, 1x1 conv to
512, max+avg pool, MLP 512-256). Departures, for masking and batch-independence: LayerNorm in
place of BatchNorm (padding never enters a statistic), and the per-cluster embedding that
carries the keypoint's 3D coordinates (their network regresses from one global cloud).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ..extractors.base import Correspondences
from .base import PnPHead, PoseEstimate, decode_allo6d_site
from .pointnet import mlp

__all__ = ["DGPnP", "EdgeConv", "knn_graph", "masked_max", "masked_pool"]

_FAR = 1e12


def knn_graph(x: torch.Tensor, valid: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """k nearest neighbours (the point itself included) among the valid points of each set.

    Args:
        x: ``(B, M, C)`` point positions or features.
        valid: ``(B, M)`` bool.
        k: neighbours per point (clamped to ``M``).

    Returns:
        ``idx (B, M, k)`` long and ``ok (B, M, k)`` bool; ``ok`` is ``False`` for neighbour
        slots that had to fall on an invalid point (sets with fewer than ``k`` valid points).
    """
    k = min(k, x.shape[1])
    d = torch.cdist(x, x)  # (B, M, M)
    d = d.masked_fill(~valid[:, None, :], _FAR)
    idx = d.topk(k, dim=-1, largest=False, sorted=False).indices
    ok = torch.gather(valid, 1, idx.flatten(1)).view_as(idx) & valid[..., None]
    return idx, ok


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x (B, M, C)``, ``idx (B, M, k)`` -> ``(B, M, k, C)`` (rows of each set's own points)."""
    B, M, k = idx.shape
    flat = (idx + torch.arange(B, device=idx.device).view(B, 1, 1) * x.shape[1]).reshape(-1)
    return x.reshape(B * x.shape[1], -1).index_select(0, flat).view(B, M, k, -1)


def edge_weights(
    pos: torch.Tensor, idx: torch.Tensor, ok: torch.Tensor, bandwidth: float, d2: torch.Tensor | None = None
) -> torch.Tensor:
    """``lambda_ij = exp(-|p_i - p_j|^2 / (2 h^2))`` over each point's neighbours, normalised to
    sum to 1 (0 on ``~ok`` slots). ``pos (B, M, 2)`` RoI-normalised 2D positions; ``h`` in
    the same units; ``d2 (B, M, k)`` the squared neighbour distances if already known.
    Returns ``(B, M, k)``."""
    if d2 is None:
        d2 = (_gather(pos, idx) - pos[:, :, None]).square().sum(-1)
    w = torch.exp(-d2 / (2.0 * bandwidth**2)) * ok
    return w / w.sum(-1, keepdim=True).clamp_min(1e-12)


class EdgeConv(nn.Module):
    """``f'_i = AGG_j lambda_ij ReLU(alpha (f_i - f_j) + beta f_i)``, then LayerNorm.

    ``alpha (f_i - f_j) + beta f_i = (alpha + beta) f_i - alpha f_j``: both terms are computed
    once per point and combined per edge, so the cost is per point, not per edge, for the
    linear part. ``aggr="weighted"`` is the paper's lambda-weighted sum; ``"max"`` is DGCNN's
    max over the neighbours (``lambda`` then only masks).
    """

    def __init__(self, in_dim: int, out_dim: int, aggr: str = "weighted") -> None:
        super().__init__()
        if aggr not in ("weighted", "max"):
            raise ValueError(f"pnp.aggr must be 'weighted' or 'max', got {aggr!r}")
        self.aggr = aggr
        self.center = nn.Linear(in_dim, out_dim)  # alpha + beta (with the bias)
        self.neighbour = nn.Linear(in_dim, out_dim, bias=False)  # alpha
        self.norm = nn.LayerNorm(out_dim)

    def forward(self, f: torch.Tensor, idx: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
        """``f (B, M, C)``, ``idx (B, M, k)``, ``lam (B, M, k)`` -> ``(B, M, out_dim)``."""
        e = torch.relu(self.center(f)[:, :, None] - _gather(self.neighbour(f), idx))  # (B, M, k, D)
        if self.aggr == "weighted":
            out = torch.einsum("bmkd,bmk->bmd", e, lam)
        else:  # e >= 0, so zeroing the masked slots leaves the max of the others
            out = (e * (lam > 0)[..., None]).max(2).values
        return self.norm(out)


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


class DGPnP(PnPHead):
    """Dynamic Graph PnP.

    Per-hypothesis input: RoI-normalised 2D position (2), confidence (1), the log mean distance
    to its 2D graph neighbours (1, a local density: outliers are isolated), and from
    ``Correspondences.feat``: the camera-frame 3D point from depth (3, metres, with a
    "depth known" flag) and RGB (3). ``use_depth=False`` drops the 3D point (the paper's depth
    ablation); ``use_rgb=False`` drops the colour; without ``feat`` both must be off.

    Args:
        k: neighbours of each hypothesis in the graphs.
        edge_dims: output widths of the EdgeConv layers (the first on the 2D graph, the rest
            on dynamic feature-space graphs).
        emb_dim: width of the 1x1 layer before the per-cluster pooling (512 in the paper).
        keypoint_dim: width of the per-cluster code combined with the 3D coordinates.
        fc: widths of the MLP after pooling over keypoints.
        bandwidth: ``h`` of the edge weights, in RoI units (0.05 = 5 % of the RoI side).
        aggr: ``"weighted"`` (paper eq. 2) or ``"max"`` (DGCNN).
        dynamic: recompute the graph in feature space after the first layer.
        use_depth, use_rgb: which parts of ``feat`` are read.
    """

    differentiable = True

    def __init__(
        self,
        k: int = 16,
        edge_dims: Sequence[int] = (32, 64),
        emb_dim: int = 512,
        keypoint_dim: int = 128,
        fc: Sequence[int] = (512, 256),
        bandwidth: float = 0.05,
        aggr: str = "weighted",
        dynamic: bool = True,
        use_depth: bool = True,
        use_rgb: bool = True,
    ) -> None:
        super().__init__()
        if k < 1:
            raise ValueError(f"pnp.k must be >= 1, got {k}")
        if bandwidth <= 0:
            raise ValueError(f"pnp.bandwidth must be > 0 (RoI units), got {bandwidth}")
        if not edge_dims:
            raise ValueError("pnp.edge_dims needs at least one EdgeConv layer")
        self.k, self.bandwidth, self.dynamic = k, bandwidth, dynamic
        self.use_depth, self.use_rgb = use_depth, use_rgb
        in_dim = 4 + (4 if use_depth else 0) + (3 if use_rgb else 0)
        dims = [in_dim, *edge_dims]
        self.edge_convs = nn.ModuleList(EdgeConv(a, b, aggr) for a, b in zip(dims[:-1], dims[1:]))
        self.embed = mlp([sum(edge_dims), emb_dim], norm=True)
        # weights of the cluster's mean pool: a learned score minus gain x log neighbour distance,
        # so isolated hypotheses (outliers) start with ~exp(-3 * 2.4) of an inlier's weight
        self.attention = nn.Linear(emb_dim, 1)
        nn.init.zeros_(self.attention.weight)
        nn.init.zeros_(self.attention.bias)
        self.density_gain = nn.Parameter(torch.tensor(3.0))
        # cluster code from [max, attention-mean of the embedding, attention-mean of the inputs]
        self.keypoint = mlp([2 * emb_dim + in_dim, keypoint_dim], norm=True)
        # (code outer [c / rho, 1]) pooled over keypoints (max + mean), plus log rho
        self.fc = mlp([2 * keypoint_dim * 4 + 1, *fc], norm=True)
        self.rot = nn.Linear(fc[-1], 6)
        self.trans = nn.Linear(fc[-1], 3)
        # linear path from the inputs' robust cluster centroids, outer the 3D coordinates and
        # summed over keypoints: sum_g X_g c_g^T is the Kabsch cross-covariance of the pose
        self.skip_rot = nn.Linear(in_dim * 4, 6, bias=False)
        self.skip_trans = nn.Linear(in_dim * 4, 3, bias=False)
        nn.init.zeros_(self.skip_rot.weight)
        nn.init.zeros_(self.skip_trans.weight)
        with torch.no_grad():  # start at the identity allocentric rotation, RoI centre, unit SITE depth
            self.rot.weight.mul_(0.1)
            self.trans.weight.mul_(0.1)
            self.rot.bias.copy_(torch.tensor([1.0, 0, 0, 0, 1.0, 0]))
            self.trans.bias.copy_(torch.tensor([0.0, 0.0, 1.0]))

    def point_features(self, corr: Correspondences) -> torch.Tensor:
        """``(N, G, M, X)`` per-hypothesis inputs (see the class docstring)."""
        parts = [corr.normalized_x2d(), corr.weight[..., None]]
        if self.use_depth or self.use_rgb:
            if corr.feat is None or corr.feat.shape[-1] < 6:
                raise ValueError(
                    "DGPnP reads Correspondences.feat = (X, Y, Z, R, G, B) per hypothesis; this extractor gives "
                    f"{None if corr.feat is None else tuple(corr.feat.shape)}. Set pnp.use_depth=false pnp.use_rgb=false "
                    "to run on 2D positions only"
                )
            if self.use_depth:
                xyz = corr.feat[..., :3]
                parts += [xyz, (xyz[..., 2:3] > 0).to(xyz.dtype)]
            if self.use_rgb:
                parts.append(corr.feat[..., 3:6])
        return torch.cat(parts, -1)

    def forward(self, corr: Correspondences) -> PoseEstimate:
        N, G, M = corr.num_instances, corr.num_groups, corr.num_hypotheses
        valid = corr.valid.reshape(N * G, M)
        pos = corr.normalized_x2d().reshape(N * G, M, 2)
        f = self.point_features(corr).reshape(N * G, M, -1)
        f = f * valid[..., None]  # padded entries may hold anything
        idx, ok = knn_graph(pos, valid, self.k)
        d2_nb = (_gather(pos, idx) - pos[:, :, None]).square().sum(-1)
        lam = edge_weights(pos, idx, ok, self.bandwidth, d2_nb)
        # local density of the cluster around each hypothesis (outliers are isolated): the log
        # mean distance to its graph neighbours, in RoI units
        d_nb = d2_nb.clamp_min(1e-12).sqrt()  # (a safe gradient at the point itself)
        density = torch.log((d_nb * ok).sum(-1, keepdim=True) / ok.sum(-1, keepdim=True).clamp_min(1) + 1e-3)
        f = torch.cat((f, density * valid[..., None]), -1)
        f_in = f
        outs = []
        for layer_i, conv in enumerate(self.edge_convs):
            if layer_i > 0 and self.dynamic:
                idx, ok = knn_graph(f, valid, self.k)
                lam = edge_weights(pos, idx, ok, self.bandwidth)
            f = conv(f, idx, lam)
            outs.append(f)
        e = self.embed(torch.cat(outs, -1))  # (N*G, M, E)
        score = (self.attention(e)[..., 0] - self.density_gain * density[..., 0]).masked_fill(~valid, float("-inf"))
        attn = torch.softmax(score, dim=1).nan_to_num(0.0) * corr.weight.reshape(N * G, M)  # empty clusters -> 0
        attn = attn / attn.sum(1, keepdim=True).clamp_min(1e-12)
        mx = masked_max(e, valid, dim=1)
        centroid = torch.einsum("bm,bmc->bc", attn, f_in)  # (N*G, X) robust centroid of the inputs
        cluster = torch.cat((mx, torch.einsum("bm,bme->be", attn, e), centroid), -1)
        code = self.keypoint(cluster).view(N, G, -1)  # (N, G, D)
        # the keypoint's 3D model coordinates, scale-normalised per instance
        gvalid = corr.valid.any(-1)  # (N, G)
        vw = corr.valid.to(corr.x3d.dtype)[..., None]
        c = (corr.x3d * vw).sum(2) / vw.sum(2).clamp_min(1.0)  # (N, G, 3)
        gw = gvalid.to(c.dtype)[..., None]
        c_mean = (c * gw).sum(1, keepdim=True) / gw.sum(1, keepdim=True).clamp_min(1.0)
        rho = (((c - c_mean).square().sum(-1, keepdim=True) * gw).sum(1) / gw.sum(1).clamp_min(1.0)).sqrt().clamp_min(1e-6)
        c_hom = torch.cat(((c - c_mean) / rho[:, None], torch.ones_like(c[..., :1])), -1)  # (N, G, 4)
        joint = (code[..., :, None] * c_hom[..., None, :]).flatten(2)  # (N, G, 4D): sum_g code_g c_g^T is Kabsch-like
        pooled = masked_pool(joint, gvalid, dim=1)  # (N, 8D)
        h = self.fc(torch.cat((pooled, rho.log()), -1))
        gw_n = gw / gw.sum(1, keepdim=True).clamp_min(1.0)
        kabsch = (centroid.view(N, G, -1, 1) * c_hom[..., None, :] * gw_n[..., None]).sum(1).flatten(1)  # (N, 4X)
        R, t = decode_allo6d_site(self.rot(h) + self.skip_rot(kabsch), self.trans(h) + self.skip_trans(kabsch), corr)
        return PoseEstimate(R=R, t=t, valid=gvalid.any(-1))
