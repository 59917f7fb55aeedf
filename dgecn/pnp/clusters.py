"""The robust front end shared by the learned PnP heads: one centroid per hypothesis group, and
the instance's cluster frame in a virtual camera that looks at the object.

Why (measured on the sphere benchmark, ``docs/fig5_cpu.md``): a 2D-3D PnP problem with ``G``
clusters of hypotheses reduces to ``G`` robust cluster centres; a head that pools raw hypotheses
(30 % of them uniform outliers) has to learn outlier rejection from scratch, and its max-pool
is dominated by the outliers. A few mean-shift iterations per cluster land within a fraction
of a pixel of the inlier mean, are differentiable in ``x2d`` and ``weight``, and give each
hypothesis a membership weight the heads pool with.

The cluster frame removes what a head should not have to learn: where the object is in the
image and how large it looks. The rays of the centroids are rotated into the *virtual camera*
whose optical axis goes through the centre of the clusters (the allocentric view of GDR-Net),
and expressed relative to their mean and RMS spread. In that frame, under weak perspective,
the centroid offsets are linear in the first two rows of the allocentric rotation
(``affine_rotation``), so the rotation is a near-linear function of the inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import math

import torch

from ..extractors.base import Correspondences
from ..geometry import view_rotation

__all__ = ["ClusterFrame", "cluster_frame", "meanshift", "to_virtual_camera", "weighted_median"]

ROBUST_INITS = ("meanshift", "none")


def weighted_median(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Per-coordinate weighted median of ``x (B, M, D)`` with weights ``w (B, M)`` >= 0 -> ``(B, D)``."""
    xs, order = x.sort(dim=1)
    ws = torch.gather(w[..., None].expand_as(x), 1, order)
    cum = ws.cumsum(1)
    half = 0.5 * cum[:, -1:]
    idx = (cum < half).sum(1, keepdim=True).clamp_max(x.shape[1] - 1)  # first index reaching half the mass
    return torch.gather(xs, 1, idx)[:, 0]


def meanshift(
    x: torch.Tensor,
    w: torch.Tensor,
    scale: torch.Tensor,
    iterations: int = 4,
    h0: float = 0.15,
    h_min: float = 0.01,
    h_max: float = 0.3,
    h_gain: float = 2.5,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mode of each set of 2D points by Gaussian mean-shift with an adaptive bandwidth.

    Starts at the weighted coordinate-wise median, runs one iteration with bandwidth
    ``h0 * scale``, then re-estimates the bandwidth from the kernel-weighted spread
    ``sigma``: ``h = clamp(h_gain sigma, h_min scale, h_max scale)``.

    Args:
        x: ``(B, M, 2)`` pixels.
        w: ``(B, M)`` >= 0 confidences (0 = padding / ignored).
        scale: ``(B,)`` pixels, the length the bandwidths are relative to (the RoI side).
        iterations: mean-shift iterations.

    Returns:
        ``centre (B, 2)`` pixels, ``sigma (B,)`` pixels (the per-axis spread of the cluster:
        the kernel-weighted RMS distance, corrected for the kernel's truncation of a Gaussian),
        ``member (B, M)`` in [0, 1]: the final kernel value of each point (0 where ``w == 0``).
        Differentiable in ``x`` and ``w`` (the median start is not).
    """
    if iterations < 1:
        raise ValueError(f"pnp.meanshift_iterations must be >= 1, got {iterations}")
    with torch.no_grad():
        c = weighted_median(x, w)  # the start; every iteration recomputes c from x and w
    h = (h0 * scale).clamp_min(1e-6)
    lo, hi = h_min * scale, h_max * scale
    for _ in range(iterations):
        d2 = (x - c[:, None]).square().sum(-1)
        k = w * torch.exp(-d2 / (2 * h[:, None].square()))
        ks = k.sum(1).clamp_min(1e-12)
        c = (k[..., None] * x).sum(1) / ks[:, None]
        d2 = (x - c[:, None]).square().sum(-1)
        var_k = ((k * d2).sum(1) / (2 * ks)).clamp_min(1e-12)
        # the kernel shrinks the spread of a Gaussian cluster: var_k = var h^2 / (h^2 + var)
        sigma = (var_k * h.square() / (h.square() - var_k).clamp_min(0.1 * h.square())).sqrt()
        h = torch.minimum(torch.maximum(h_gain * sigma, lo), hi)
    member = torch.exp(-(x - c[:, None]).square().sum(-1) / (2 * h[:, None].square())) * (w > 0)
    return c, sigma, member


def to_virtual_camera(x2d: torch.Tensor, K: torch.Tensor, V: torch.Tensor) -> torch.Tensor:
    """Pixels to normalised coordinates of the virtual camera ``V`` (same centre as the camera).

    Args:
        x2d: ``(N, ..., 2)`` pixels; K: ``(N, 3, 3)``; V: ``(N, 3, 3)`` the virtual camera's
            axes in camera coordinates (``view_rotation`` of its optical axis).

    Returns:
        ``(N, ..., 2)`` ``(x/z, y/z)`` of the ray ``V^T K^-1 [u, v, 1]``.
    """
    N = x2d.shape[0]
    shape = x2d.shape
    h = torch.cat((x2d.reshape(N, -1, 2), torch.ones_like(x2d.reshape(N, -1, 2)[..., :1])), -1)  # (N, P, 3)
    ray = h @ (V.transpose(1, 2) @ torch.linalg.inv(K)).transpose(1, 2)
    return (ray[..., :2] / ray[..., 2:].clamp_min(1e-6)).reshape(shape)


@dataclass
class ClusterFrame:
    """Robust per-group centroids of ``N`` instances with ``G`` groups, and their frame.

    Attributes:
        centroid: ``(N, G, 2)`` pixels, the robust centre of each group's hypotheses.
        sigma: ``(N, G)`` pixels, the robust spread of each group around its centre.
        member: ``(N, G, M)`` in [0, 1], each hypothesis' membership of its group's mode.
        mass: ``(N, G)`` the member-weighted confidence of each group (0 = empty group).
        x3d: ``(N, G, 3)`` metres, the member-weighted model point of each group.
        gvalid: ``(N, G)`` bool, groups with any valid hypothesis.
        V: ``(N, 3, 3)`` the virtual camera (its axis through the mean of the centroids).
        uv: ``(N, G, 2)`` the centroids in the frame: virtual normalised coordinates minus
            their mean, divided by ``spread``.
        spread: ``(N,)`` RMS distance of the centroids from their mean in virtual normalised
            coordinates (dimensionless, about the object's angular size).
        offset: ``(N, 2)`` the mean of the centroids in virtual normalised coordinates.
        X: ``(N, G, 3)`` the group model points relative to their mean, divided by ``rho``.
        X_mean: ``(N, 3)`` metres; rho: ``(N,)`` metres, RMS radius of the group points.
    """

    centroid: torch.Tensor
    sigma: torch.Tensor
    member: torch.Tensor
    mass: torch.Tensor
    x3d: torch.Tensor
    gvalid: torch.Tensor
    V: torch.Tensor
    uv: torch.Tensor
    spread: torch.Tensor
    offset: torch.Tensor
    X: torch.Tensor
    X_mean: torch.Tensor
    rho: torch.Tensor

    @property
    def depth(self) -> torch.Tensor:
        """``(N,)`` metres: the depth of the mean group point along the virtual axis that its
        angular size suggests, ``rho sqrt(2/3) / spread`` (the RMS projected radius of an
        isotropic point set of RMS radius ``rho`` is ``rho sqrt(2/3)``)."""
        return self.rho * math.sqrt(2.0 / 3.0) / self.spread

    @property
    def group_weight(self) -> torch.Tensor:
        """``(N, G)`` weights of the groups in a fit, summing to 1 per instance: the mass over
        the squared spread (the inverse variance of a centroid), normalised."""
        w = self.mass / (self.sigma.square() + 1.0) * self.gvalid  # sigma in pixels, + 1 px^2
        return w / w.sum(1, keepdim=True).clamp_min(1e-12)

    def normalize(self, x2d: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
        """``(N, G, M, 2)`` pixels -> the same points in the frame (like ``uv``)."""
        return (to_virtual_camera(x2d, K, self.V) - self.offset[:, None, None]) / self.spread[:, None, None, None]


def cluster_frame(
    corr: Correspondences,
    robust_init: str = "meanshift",
    iterations: int = 4,
    h0: float = 0.15,
    h_min: float = 0.01,
    h_max: float = 0.3,
) -> ClusterFrame:
    """Robust centroids and the cluster frame of ``corr`` (see the module docstring).

    Args:
        robust_init: ``"meanshift"`` (robust centres and memberships) or ``"none"`` (the
            confidence-weighted mean and spread of all hypotheses, every member weight 1: the
            outlier-sensitive ablation).
        iterations, h0, h_min, h_max: mean-shift settings; bandwidths in RoI units.
    """
    if robust_init not in ROBUST_INITS:
        raise ValueError(f"pnp.robust_init must be one of {ROBUST_INITS}, got {robust_init!r}")
    N, G, M = corr.num_instances, corr.num_groups, corr.num_hypotheses
    w = (corr.weight * corr.valid).reshape(N * G, M)
    x = corr.x2d.reshape(N * G, M, 2)
    if robust_init == "meanshift":
        scale = corr.roi_scale[:, None].expand(N, G).reshape(-1)
        c, sigma, member = meanshift(x, w, scale, iterations, h0, h_min, h_max)
    else:
        ws = w.sum(1).clamp_min(1e-12)
        c = (w[..., None] * x).sum(1) / ws[:, None]
        sigma = ((w * (x - c[:, None]).square().sum(-1)).sum(1) / (2 * ws)).clamp_min(1e-12).sqrt()
        member = (w > 0).to(x.dtype)
    km = member * w
    mass = km.sum(1) / w.sum(1).clamp_min(1e-12)
    x3d = (km[..., None] * corr.x3d.reshape(N * G, M, 3)).sum(1) / km.sum(1).clamp_min(1e-12)[:, None]
    centroid, sigma, member = c.view(N, G, 2), sigma.view(N, G), member.view(N, G, M)
    mass, x3d = mass.view(N, G), x3d.view(N, G, 3)
    gvalid = corr.valid.any(-1) & (mass > 0)
    gw = gvalid.to(x.dtype)
    gw_n = gw / gw.sum(1, keepdim=True).clamp_min(1.0)
    # the virtual camera looks through the mean of the centroids
    mean_px = (centroid * gw_n[..., None]).sum(1)
    ray = torch.cat((mean_px, torch.ones_like(mean_px[:, :1])), -1)[..., None]
    d = (torch.linalg.inv(corr.K) @ ray)[..., 0]
    V = view_rotation(d)
    q = to_virtual_camera(centroid, corr.K, V)
    offset = (q * gw_n[..., None]).sum(1)
    spread = (((q - offset[:, None]).square().sum(-1) * gw_n).sum(1)).clamp_min(1e-12).sqrt()
    spread = spread.clamp_min(1e-4)
    uv = (q - offset[:, None]) / spread[:, None, None] * gw[..., None]
    X_mean = (x3d * gw_n[..., None]).sum(1)
    rho = (((x3d - X_mean[:, None]).square().sum(-1) * gw_n).sum(1)).clamp_min(1e-12).sqrt().clamp_min(1e-6)
    X = (x3d - X_mean[:, None]) / rho[:, None, None] * gw[..., None]
    return ClusterFrame(centroid, sigma, member, mass, x3d, gvalid, V, uv, spread, offset, X, X_mean, rho)
