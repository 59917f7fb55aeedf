"""``model.test_refine=icp``: a pose refined against the camera-frame surface the extractor saw (its
RoI's dense points from the depth map, inside the predicted mask), by rigid ICP, at test time.

DG-PnP's pose comes from nine keypoints; the depth network gives, besides them, the visible surface
of the object on every cell of the RoI. Given the model, that surface constrains all six degrees
of freedom: point-to-point ICP (Besl & McKay 1992) pairs each observed point with its nearest
model point under the current pose and solves the rigid motion that best aligns the pairs
(Kabsch/Umeyama, no scale), ``iterations`` times. Each observed point looks for its nearest
model point (not the reverse), so a partial view pairs with the part of the model it shows.

ICP only finds the nearest minimum: a pose turned 20-40 deg may settle where a part of the
surface fits the wrong part of the model. ``starts > 1`` runs it from the pose and from
``starts - 1`` turns of it by ``start_angle`` about axes spread over the sphere
(``start_rotations``), all instances and starts in one batch, and keeps each instance's result
whose observed points lie closest to the model (RMS), before the gate below.

The pairs of ``trim`` x their number with the smallest distances take part (1 = all). The refined
pose replaces the head's only where it explains the surface clearly better: its RMS point-to-model
distance is below ``accept_ratio`` times the head's pose's (a pose that ICP moves without a
clearly better fit is kept; with a DRN depth whose shape on the objects is poor, ICP otherwise
drifts). The model points' spacing sets a floor under that distance (3-5 mm with 500 points on
the synth objects), so a pose already within a few millimetres is kept by the gate too. Measured
on synth (docs/dgecn_synth_measurements.md): with the DRN's depth it helps where that depth is
good on the objects (a depth-refit ``profile=cpu_long`` run), and more with exact depth (RGB-D
input, ``model.test_depth=gt``).
"""

from __future__ import annotations

import math

import torch

from ..geometry import axis_angle_to_matrix

__all__ = ["nearest_model_points", "refine_icp", "rigid_fit", "start_rotations", "subsample_valid"]


def subsample_valid(points: torch.Tensor, valid: torch.Tensor, max_points: int) -> tuple[torch.Tensor, torch.Tensor]:
    """At most ``max_points`` of each row's valid ``points (N, Q, 3)`` (``valid (N, Q)``), evenly
    spread over them (every ``ceil(count / max_points)``-th in order): ``(N, Q', 3)`` and their
    validity ``(N, Q')``, ``Q' = min(Q, max_points)``."""
    count = valid.sum(1, keepdim=True)
    stride = (count + max_points - 1).div(max_points, rounding_mode="floor").clamp_min(1)
    rank = valid.long().cumsum(1) - 1
    keep = valid & (rank % stride == 0)
    order = torch.argsort((~keep).to(torch.int8), dim=1, stable=True)[:, : min(points.shape[1], max_points)]
    return points.gather(1, order[..., None].expand(-1, -1, 3)), keep.gather(1, order)


def nearest_model_points(query: torch.Tensor, points: torch.Tensor, chunk: int = 4096) -> tuple[torch.Tensor, torch.Tensor]:
    """For each of ``query (N, Q, 3)`` the nearest of ``points (N, P, 3)`` (the same frame and
    units): its distance ``(N, Q)`` and index ``(N, Q)`` long. Exhaustive, ``chunk`` queries at a
    time (memory ``N x chunk x P``)."""
    dist, index = [], []
    for q in query.split(chunk, dim=1):
        d, i = torch.cdist(q, points, compute_mode="donot_use_mm_for_euclid_dist").min(-1)  # exact, not |a|^2 - 2ab + |b|^2
        dist.append(d)
        index.append(i)
    return torch.cat(dist, 1), torch.cat(index, 1)


def rigid_fit(source: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rotation ``R (N, 3, 3)`` and translation ``t (N, 3)`` minimising ``sum_q w_q |R s_q + t -
    y_q|^2`` over ``source (N, Q, 3)``, ``target (N, Q, 3)`` and ``weight (N, Q) >= 0`` (Kabsch:
    the SVD of the weighted cross-covariance, its determinant's sign fixed so ``R`` is a rotation).
    A row whose weights sum to 0 gives the identity."""
    w = weight.clamp_min(0.0)
    total = w.sum(1, keepdim=True)
    wn = w / total.clamp_min(1e-12)
    cs = (wn[..., None] * source).sum(1)
    ct = (wn[..., None] * target).sum(1)
    H = ((source - cs[:, None]) * wn[..., None]).transpose(1, 2) @ (target - ct[:, None])  # (N, 3, 3)
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    sign = torch.sign(torch.linalg.det(V @ U.transpose(1, 2)))
    D = torch.diag_embed(torch.stack((torch.ones_like(sign), torch.ones_like(sign), torch.where(sign == 0, torch.ones_like(sign), sign)), -1))
    R = V @ D @ U.transpose(1, 2)
    t = ct - (R @ cs[..., None])[..., 0]
    empty = total[:, 0] <= 0
    eye = torch.eye(3, dtype=R.dtype, device=R.device).expand_as(R)
    return torch.where(empty[:, None, None], eye, R), torch.where(empty[:, None], torch.zeros_like(t), t)


def start_rotations(count: int, angle: float, dtype: torch.dtype = torch.float32, device: torch.device | None = None) -> torch.Tensor:
    """``(count, 3, 3)``: the identity, then ``count - 1`` rotations by ``angle`` radians about axes
    spread evenly over the sphere (a Fibonacci lattice), deterministic."""
    if count < 1:
        raise ValueError(f"model.icp_refine.starts must be >= 1, got {count}")
    n = count - 1
    i = torch.arange(n, dtype=torch.float64)
    z = 1.0 - (2.0 * i + 1.0) / max(n, 1)
    r = (1.0 - z * z).clamp_min(0.0).sqrt()
    phi = i * math.pi * (3.0 - math.sqrt(5.0))  # the golden angle
    axes = torch.stack((r * phi.cos(), r * phi.sin(), z), 1)
    turns = axis_angle_to_matrix(torch.cat((torch.zeros(1, 3, dtype=torch.float64), axes * angle)))
    return turns.to(dtype=dtype, device=device)


def _rms_to_model(R: torch.Tensor, t: torch.Tensor, model_points: torch.Tensor, observed: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """``(N,)`` metres: the RMS distance of the valid observed points to the model at ``(R, t)``."""
    d, _ = nearest_model_points((observed - t[:, None]) @ R, model_points)
    w = valid.to(d.dtype)
    return ((d.square() * w).sum(1) / w.sum(1).clamp_min(1.0)).sqrt()


def refine_icp(
    R: torch.Tensor,
    t: torch.Tensor,
    model_points: torch.Tensor,
    observed: torch.Tensor,
    observed_valid: torch.Tensor,
    iterations: int,
    trim: float = 1.0,
    accept_ratio: float = 1.0,
    max_points: int | None = None,
    min_points: int = 20,
    tol: float = 1e-6,
    starts: int = 1,
    start_angle: float = 0.5,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The pose ``(R (N, 3, 3), t (N, 3) metres)`` refined by point-to-point ICP against the
    camera-frame ``observed (N, Q, 3)`` metres surface points (``observed_valid (N, Q)``) of the
    model ``model_points (N, P, 3)`` metres (model frame), and ``refined (N,)`` bool.

    Each of ``iterations`` steps pairs every valid observed point with its nearest model point
    under the current pose, keeps the ``trim`` fraction of the pairs closest (at least 3), and
    solves the rigid motion that aligns them (``rigid_fit``); the steps stop early once no pose
    moves by more than ``tol`` (rotation-matrix entries, metres). ``max_points``: at most this
    many of each instance's valid points take part (``subsample_valid``; None = all). ``starts``: ICP runs from
    the pose and from ``starts - 1`` turns of it by ``start_angle`` radians about its origin
    (``start_rotations``; cost x ``starts``), and each instance keeps the result with the smallest
    RMS distance of its observed points to the model. An instance keeps its input pose
    when it has fewer than ``min_points`` valid points, when the result is not finite, or when
    the result's RMS distance of the observed points to the model is not below ``accept_ratio``
    times the input pose's (1 = any improvement)."""
    if iterations < 1:
        raise ValueError(f"model.icp_refine.iterations must be >= 1, got {iterations}")
    if not 0.0 < trim <= 1.0:
        raise ValueError(f"model.icp_refine.trim must be in (0, 1], got {trim}")
    if not accept_ratio > 0.0:
        raise ValueError(f"model.icp_refine.accept_ratio must be > 0, got {accept_ratio}")
    if max_points is not None and max_points < 1:
        raise ValueError(f"model.icp_refine.max_points must be >= 1, got {max_points}")
    if starts < 1:
        raise ValueError(f"model.icp_refine.starts must be >= 1, got {starts}")
    if R.shape[0] == 0:
        return R, t, torch.zeros(0, dtype=torch.bool, device=R.device)
    R0, t0 = R, t
    R, t, model_points, observed = (x.float() for x in (R, t, model_points, observed))
    valid = observed_valid & (observed[..., 2] > 1e-3) & torch.isfinite(observed).all(-1)
    observed = torch.where(valid[..., None], observed, torch.zeros_like(observed))
    if max_points is not None and observed.shape[1] > max_points:
        observed, valid = subsample_valid(observed, valid, max_points)
    count = valid.sum(1)
    n_keep = torch.ceil(trim * count.to(torch.float32)).long().clamp(min=3)
    rows = torch.arange(R.shape[0], device=R.device)
    C = int(starts)
    if C > 1:  # each instance's pose turned about its origin by start_rotations, all run at once
        D = start_rotations(C, start_angle, R.dtype, R.device)
        Ri = (D[None] @ R[:, None]).reshape(-1, 3, 3)
        ti = t.repeat_interleave(C, 0)
        model_points, observed, valid = (x.repeat_interleave(C, 0) for x in (model_points, observed, valid))
        n_keep = n_keep.repeat_interleave(C, 0)
        rows = torch.arange(Ri.shape[0], device=R.device)
    else:
        Ri, ti = R, t
    for _ in range(iterations):
        dist, index = nearest_model_points((observed - ti[:, None]) @ Ri, model_points)  # observed in the model frame
        dist = dist.masked_fill(~valid, float("inf"))
        if trim < 1.0:
            ranked = dist.sort(1).values
            cut = ranked[rows, (n_keep - 1).clamp(max=dist.shape[1] - 1)]
            use = valid & (dist <= cut[:, None])
        else:
            use = valid
        R_new, t_new = rigid_fit(model_points[rows[:, None], index], observed, use.to(observed.dtype))
        moved = max(float((R_new - Ri).abs().max()), float((t_new - ti).abs().max()))
        Ri, ti = R_new, t_new
        if moved <= tol:
            break
    if C > 1:  # each instance's start whose result fits its surface best
        rms = _rms_to_model(Ri, ti, model_points, observed, valid)
        rms = torch.where(torch.isfinite(rms) & torch.isfinite(Ri).flatten(1).all(1) & torch.isfinite(ti).all(1), rms, torch.full_like(rms, float("inf")))
        best = rms.view(-1, C).argmin(1) + torch.arange(R.shape[0], device=R.device) * C
        Ri, ti = Ri[best], ti[best]
        model_points, observed, valid = model_points[best], observed[best], valid[best]
    ok = (count >= min_points) & torch.isfinite(Ri).flatten(1).all(1) & torch.isfinite(ti).all(1)
    if ok.any():
        better = _rms_to_model(Ri, ti, model_points, observed, valid) < accept_ratio * _rms_to_model(R, t, model_points, observed, valid)
        ok &= better
    R_out = torch.where(ok[:, None, None], Ri.to(R0.dtype), R0)
    t_out = torch.where(ok[:, None], ti.to(t0.dtype), t0)
    return R_out, t_out, ok
