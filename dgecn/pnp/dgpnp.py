"""DG-PnP: the Dynamic Graph PnP of DGECN (paper section 3.3), on the shared robust front end.

Each keypoint's hypothesis cluster is a graph. Edge convolution (DGCNN's asymmetric edge
function) ``g(f_i, f_j) = ReLU(alpha (f_i - f_j) + beta f_i)`` is aggregated over the k nearest
neighbours with weights ``lambda_j`` from the 2D distance between the hypotheses (paper eq. 2);
the first graph is built on the 2D positions, the second on the first layer's features (the
"dynamic graph"). Per-hypothesis features (2D position, depth, RGB, confidence) are embedded
and pooled per cluster (max + mean, weighted by the robust membership), each cluster is
combined with its keypoint's 3D model coordinates and the clusters are pooled over keypoints,
so the head is invariant to the order of hypotheses and of keypoints; an MLP (512-256) gives
the rotation and translation parameters that ``LearnedPnPHead`` decodes.

Structure and widths: the authors' released ``DG_PnP`` runs EdgeConv 6->32 and 64->64, a 1x1
layer to 512 on every point, then max+avg pooling and an MLP 512-256. Here the wide (512) layer
runs after the per-cluster pooling, on ``G`` cluster codes per instance instead of on the
``G x M`` hypotheses (1,600 on the sphere benchmark), and the points are embedded at
``point_dim`` (128): the training step is about 10x cheaper with the same components.
Departures, for masking and batch-independence: LayerNorm in place of BatchNorm (padding never
enters a statistic), and the per-cluster embedding that carries the keypoint's 3D coordinates
(their network regresses from one global cloud). Inputs are expressed in the cluster frame
(``clusters.py``), which is what made the head learn on the sphere benchmark.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ..extractors.base import Correspondences
from .clusters import ClusterFrame
from .decode import affine_rot6d
from .learned import LearnedPnPHead
from .layers import masked_max, masked_pool, mlp

__all__ = ["DGPnP", "EdgeConv", "edge_weights", "knn_graph"]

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


class DGPnP(LearnedPnPHead):
    """Dynamic Graph PnP.

    Per-hypothesis input, in the cluster frame: 2D position (2), offset from its cluster's
    robust centre (2), membership (1), confidence (1), the log mean distance to its 2D graph
    neighbours (1, a local density: outliers are isolated), and from ``Correspondences.feat``:
    the depth of its camera-frame 3D point relative to the cluster frame's depth estimate in
    units of the object's size, with a "depth known" flag (2), and RGB (3). ``use_depth=False``
    drops the depth (the paper's Table 4 ablation); ``use_rgb=False`` drops the colour; without
    ``feat`` both must be off.

    Args:
        k: neighbours of each hypothesis in the graphs.
        edge_dims: output widths of the EdgeConv layers (the first on the 2D graph, the rest
            on dynamic feature-space graphs).
        point_dim: width of the per-hypothesis embedding that is pooled per cluster.
        emb_dim: width of the wide layer on the pooled cluster codes (512 in the paper).
        keypoint_dim: width of the per-cluster code combined with the 3D coordinates.
        fc: widths of the MLP after pooling over keypoints.
        bandwidth: ``h`` of the edge weights, in cluster-frame units (1 = the RMS distance of
            the cluster centres from their mean).
        graph_points: the graphs are built on the ``graph_points`` hypotheses of each cluster
            with the largest membership x confidence (``None`` = all): the outliers a robust
            centre discards carry no information, and the graph costs grow with the points
            (k-NN quadratically). 64 of the sphere's 200 make a training step ~4x cheaper.
        aggr: ``"weighted"`` (paper eq. 2) or ``"max"`` (DGCNN).
        dynamic: recompute the graph in feature space after the first layer.
        use_depth, use_rgb: which parts of ``feat`` are read.
        **learned: ``LearnedPnPHead`` options (robust_init, rot6d, rot_init, translation, refine, ...).
    """

    def __init__(
        self,
        k: int = 10,
        edge_dims: Sequence[int] = (32, 64),
        point_dim: int = 128,
        emb_dim: int = 512,
        keypoint_dim: int = 128,
        fc: Sequence[int] = (512, 256),
        bandwidth: float = 0.1,
        graph_points: int | None = 64,
        aggr: str = "weighted",
        dynamic: bool = True,
        use_depth: bool = True,
        use_rgb: bool = True,
        **learned,
    ) -> None:
        super().__init__(**learned)
        if k < 1:
            raise ValueError(f"pnp.k must be >= 1, got {k}")
        if bandwidth <= 0:
            raise ValueError(f"pnp.bandwidth must be > 0 (cluster-frame units), got {bandwidth}")
        if not edge_dims:
            raise ValueError("pnp.edge_dims needs at least one EdgeConv layer")
        if graph_points is not None and graph_points < 1:
            raise ValueError(f"pnp.graph_points must be >= 1 or null, got {graph_points}")
        self.k, self.bandwidth, self.dynamic, self.graph_points = k, bandwidth, dynamic, graph_points
        self.use_depth, self.use_rgb = use_depth, use_rgb
        in_dim = 7 + (2 if use_depth else 0) + (3 if use_rgb else 0)
        dims = [in_dim, *edge_dims]
        self.edge_convs = nn.ModuleList(EdgeConv(a, b, aggr) for a, b in zip(dims[:-1], dims[1:]))
        self.embed = mlp([in_dim + sum(edge_dims), point_dim], norm=True)
        # cluster code from [max, member-weighted mean of the embedding, member-weighted mean of
        # the inputs, the centre in the frame, log spread, mass]: the wide layer runs here
        self.keypoint = mlp([2 * point_dim + in_dim + 4, emb_dim, keypoint_dim], norm=True)
        # (code outer [X_g, 1]) pooled over keypoints (max + mean), plus the affine rotation
        # prior (6) and the log angular size of the object (1)
        self.fc = mlp([2 * keypoint_dim * 4 + 7, *fc], norm=True)
        self.out = self.pose_output(fc[-1])

    def point_features(self, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
        """``(N, G, M, X - 1)`` per-hypothesis inputs (the class docstring, less the density)."""
        pos = frame.normalize(corr.x2d, corr.K)
        parts = [pos, pos - frame.uv[:, :, None], frame.member[..., None], corr.weight[..., None]]
        if self.use_depth or self.use_rgb:
            if corr.feat is None or corr.feat.shape[-1] < 6:
                raise ValueError(
                    "DGPnP reads Correspondences.feat = (X, Y, Z, R, G, B) per hypothesis; this extractor gives "
                    f"{None if corr.feat is None else tuple(corr.feat.shape)}. Set pnp.use_depth=false pnp.use_rgb=false "
                    "to run on 2D positions only"
                )
            if self.use_depth:
                xyz = corr.feat[..., :3]
                known = (xyz[..., 2:3] > 0).to(xyz.dtype)
                z_virtual = (xyz @ frame.V[:, None])[..., 2:3]  # V^T p, its z: depth along the virtual axis
                z_frame = frame.depth[:, None, None, None]
                dz = ((z_virtual - z_frame) / frame.rho[:, None, None, None]).clamp(-5, 5) * known
                parts += [dz, known]
            if self.use_rgb:
                parts.append(corr.feat[..., 3:6] - 0.5)
        return torch.cat(parts, -1)

    def regress(self, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
        N, G, M = corr.num_instances, corr.num_groups, corr.num_hypotheses
        valid = corr.valid.reshape(N * G, M)
        f = self.point_features(corr, frame).reshape(N * G, M, -1)
        member = frame.member.reshape(N * G, M) * valid
        conf = corr.weight.reshape(N * G, M)
        if self.graph_points is not None and self.graph_points < M:
            score = (member * conf).masked_fill(~valid, -1.0)
            keep = score.topk(self.graph_points, dim=1).indices  # (N*G, P): an index selection, no gradient needed
            f = torch.gather(f, 1, keep[..., None].expand(-1, -1, f.shape[-1]))
            valid, member, conf = (torch.gather(x, 1, keep) for x in (valid, member, conf))
            M = self.graph_points
        pos = f[..., :2]
        idx, ok = knn_graph(pos, valid, self.k)
        d2_nb = (_gather(pos, idx) - pos[:, :, None]).square().sum(-1)
        lam = edge_weights(pos, idx, ok, self.bandwidth, d2_nb)
        d_nb = d2_nb.clamp_min(1e-12).sqrt()  # (a safe gradient at the point itself)
        density = torch.log((d_nb * ok).sum(-1, keepdim=True) / ok.sum(-1, keepdim=True).clamp_min(1) + 1e-3)
        f = torch.cat((f, density), -1) * valid[..., None]  # padded entries may hold anything
        f_in, outs = f, [f]
        for layer_i, conv in enumerate(self.edge_convs):
            if layer_i > 0 and self.dynamic:
                idx, ok = knn_graph(f, valid, self.k)
                lam = edge_weights(pos, idx, ok, self.bandwidth)
            f = conv(f, idx, lam)
            outs.append(f)
        e = self.embed(torch.cat(outs, -1))  # (N*G, M, P) >= 0
        mx = masked_max(e * member[..., None], valid, dim=1)  # outliers (membership ~0) cannot win
        wm = member * conf
        wm = wm / wm.sum(1, keepdim=True).clamp_min(1e-12)
        rel_rms = (f_in[..., 2:4].square().sum(-1) * wm).sum(1, keepdim=True).clamp_min(1e-12).sqrt()
        cluster = torch.cat(
            (mx, torch.einsum("bm,bmc->bc", wm, e), torch.einsum("bm,bmc->bc", wm, f_in), frame.uv.reshape(N * G, 2),
             rel_rms.log(), frame.mass.reshape(N * G, 1)), -1
        )
        code = self.keypoint(cluster).view(N, G, -1)  # (N, G, D)
        gvalid = frame.gvalid
        X_hom = torch.cat((frame.X, torch.ones_like(frame.X[..., :1])), -1)  # (N, G, 4)
        joint = (code[..., :, None] * X_hom[..., None, :]).flatten(2)  # (N, G, 4D): sum_g code_g X_g^T is Kabsch-like
        pooled = masked_pool(joint, gvalid, dim=1)  # (N, 8D)
        prior = affine_rot6d(frame, self.rot6d)
        h = self.fc(torch.cat((pooled, prior, frame.spread.log()[:, None]), -1))
        return self.out(h)
