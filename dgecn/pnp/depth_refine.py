"""``model.test_refine=depth``: a pose's depth refined against the camera-frame surface points the
extractor read (its hypotheses' 3D points), by comparing them with the object model rendered at
the pose, at test time.

DG-PnP's ``translation=depth`` puts the object at the median depth of the visible surface plus a
*regressed* offset from that surface to the object's centre. The offset depends on how the object
is turned and which part of it is seen, and it is what is left of the depth error when the depth
is exact: on the synth test split, with the GT depth map, 11 mm of median depth error at 576
steps (docs/dgecn_synth_measurements.md). Given the estimated rotation and the model, the offset
is geometry: render the model's visible surface at the pose (a z-buffer of its points on a grid
of ``cells_per_diameter`` cells across the object's projected diameter, each cell the mean depth
of its front layer of points, holes of one cell closed by the 3x3 neighbourhood's nearest
surface), read it at the observed points' pixels, and move the
object along its viewing ray by the median of ``observed z - rendered z``; a few times, since the
rendering moves with it. Moving along the ray keeps the object's projection (up to its size), so
the rotation and the 2D position stay as the head gave them.

It needs exact-ish depth to help (RGB-D input, ``model.test_depth=gt``): with the DRN's depth
the head's regressed offset partly compensates the DRN's own bias on the objects, which the
geometric one cannot.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import project, transform
from .clusters import weighted_median

__all__ = ["refine_depth_along_ray", "render_depth"]


def render_depth(
    points: torch.Tensor,
    K: torch.Tensor,
    centre: torch.Tensor,
    cell: torch.Tensor,
    size: int,
    query: torch.Tensor,
    layer: torch.Tensor,
) -> torch.Tensor:
    """The visible surface's depth ``(N, Q)`` metres of camera-frame model ``points (N, P, 3)``
    (those in front of the camera) at the pixels ``query (N, Q, 2)``, from a z-buffer on a ``size x
    size`` grid of square ``cell (N,)``-pixel cells centred on ``centre (N, 2)`` pixels.

    A cell's depth is the mean of its points within ``layer (N,)`` metres of its nearest one (its
    front layer: the nearest alone sits before the surface by half the cell's slope, about 3 mm
    at 16 cells across a synth object); an empty cell takes the nearest depth of its 3x3
    neighbourhood (the points' gaps). ``inf`` where the grid sees no surface (outside it, or no
    point near)."""
    N = points.shape[0]
    origin = centre - 0.5 * size * cell[:, None]

    def cells(uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ij = torch.floor((uv - origin[:, None]) / cell[:, None, None]).long()
        inside = (ij >= 0).all(-1) & (ij < size).all(-1)
        return ij.clamp(0, size - 1), inside

    ij, inside = cells(project(points, K))
    keep = inside & (points[..., 2] > 1e-3)
    flat = ((torch.arange(N, device=points.device)[:, None] * size + ij[..., 1]) * size + ij[..., 0]).reshape(-1)
    big = torch.finfo(points.dtype).max
    z = torch.where(keep, points[..., 2], torch.full_like(points[..., 2], big)).reshape(-1)
    nearest = torch.full((N * size * size,), big, dtype=points.dtype, device=points.device).scatter_reduce(0, flat, z, reduce="amin")
    front = (keep.reshape(-1) & (z <= nearest[flat] + layer.repeat_interleave(points.shape[1]))).to(points.dtype)
    total = torch.zeros_like(nearest).index_add(0, flat, front * z)  # z is finite (big) where not kept, and front 0
    count = torch.zeros_like(nearest).index_add(0, flat, front)
    zbuf = torch.where(count > 0, total / count.clamp_min(1), torch.full_like(nearest, big)).view(N, 1, size, size)
    near = -F.max_pool2d(-zbuf, 3, stride=1, padding=1)
    zbuf = torch.where(zbuf < big, zbuf, near)[:, 0]
    qij, qin = cells(query)
    zq = zbuf[torch.arange(N, device=points.device)[:, None], qij[..., 1], qij[..., 0]]
    return torch.where(qin & (zq < big), zq, torch.full_like(zq, float("inf")))


def refine_depth_along_ray(
    R: torch.Tensor,
    t: torch.Tensor,
    model_points: torch.Tensor,
    diameter: torch.Tensor,
    K: torch.Tensor,
    observed: torch.Tensor,
    observed_valid: torch.Tensor,
    iterations: int,
    cells_per_diameter: int,
    min_points: int = 5,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The translation ``(N, 3)`` metres moved along its ray so the model (``model_points (N, P,
    3)`` metres, model frame; ``diameter (N,)`` metres) rendered at ``(R (N, 3, 3), t)`` meets the
    camera-frame ``observed (N, Q, 3)`` metres surface points (``observed_valid (N, Q)``) in
    depth, and ``refined (N,)`` bool. Each of ``iterations`` steps moves the depth by the median
    of ``observed z - rendered z`` over the observed points the rendering covers (at most half
    a diameter a step); an instance with fewer than ``min_points`` of them keeps its ``t``."""
    if iterations < 1 or cells_per_diameter < 2:
        raise ValueError(f"model.depth_refine: iterations must be >= 1 and cells_per_diameter >= 2, got {iterations}, {cells_per_diameter}")
    R, t, model_points, diameter, K, observed = (x.float() for x in (R, t, model_points, diameter, K, observed))
    ok_obs = observed_valid & (observed[..., 2] > 1e-3) & torch.isfinite(observed).all(-1)
    query = project(observed, K)
    size = 3 * cells_per_diameter  # +-1.5 diameters around the projected origin
    refined = torch.zeros(t.shape[0], dtype=torch.bool, device=t.device)
    for _ in range(iterations):
        front = t[:, 2] > 1e-3
        tz = t[:, 2].clamp_min(1e-3)
        cell = (K[:, 0, 0] * diameter / tz / cells_per_diameter).clamp_min(1e-3)
        z_r = render_depth(transform(model_points, R, t), K, project(t[:, None], K)[:, 0], cell, size, query, diameter / cells_per_diameter)
        use = ok_obs & torch.isfinite(z_r)
        resid = torch.where(use, observed[..., 2] - z_r, torch.zeros_like(z_r))
        dz = weighted_median(resid[..., None], use.float())[:, 0].clamp(-0.5 * diameter, 0.5 * diameter)
        step = front & (use.sum(1) >= min_points) & torch.isfinite(dz) & (tz + dz > 1e-3)
        t = torch.where(step[:, None], t * ((tz + dz) / tz)[:, None], t)
        refined |= step
    return t, refined
