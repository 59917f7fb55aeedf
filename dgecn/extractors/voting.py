"""PVNet's RANSAC voting (Peng et al., CVPR 2019, section 3.2), batched and differentiable in
the hypotheses; written from the paper and the facts of ``clean-pvnet``'s
``ransac_voting_layer`` (inlier test ``cos >= 0.999``, hypotheses from pairs of mask pixels).

Every pixel ``p`` of an instance's mask predicts, per keypoint, a unit vector ``v_p`` pointing
to it. A hypothesis is the intersection of the lines of two random mask pixels; a pixel votes
for a hypothesis ``h`` when ``v_p . (h - p) / |h - p| >= inlier_cos``. The hypotheses and their
inlier ratios are PVNet's voting distribution: its mean and covariance are the uncertainty
that PVNet's PnP weighs by, and here they are handed on as the cluster of each keypoint (the
inlier ratio is each hypothesis' weight), so that any PnP head can read them.
"""

from __future__ import annotations

import torch

__all__ = ["line_intersections", "ransac_voting"]


def line_intersections(p1: torch.Tensor, d1: torch.Tensor, p2: torch.Tensor, d2: torch.Tensor, eps: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """Intersections of the lines ``p1 + a d1`` and ``p2 + b d2``.

    Args:
        p1, d1, p2, d2: ``(..., 2)`` points and directions (any length).

    Returns:
        ``x (..., 2)`` and ``ok (...)`` bool: False where the lines are (nearly) parallel
        (``|d1 x d2| <= eps |d1| |d2|``); ``x`` is ``p1`` there.
    """
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    ok = cross.abs() > eps * d1.norm(dim=-1) * d2.norm(dim=-1)
    w = p2 - p1
    a = (w[..., 0] * d2[..., 1] - w[..., 1] * d2[..., 0]) / torch.where(ok, cross, torch.ones_like(cross))
    return p1 + torch.where(ok, a, torch.zeros_like(a))[..., None] * d1, ok


def ransac_voting(
    points: torch.Tensor,
    vectors: torch.Tensor,
    valid: torch.Tensor,
    num_hypotheses: int = 64,
    inlier_cos: float = 0.999,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Keypoint hypotheses from the vector field of each instance.

    Args:
        points: ``(n, P, 2)`` pixel positions of the candidate pixels (e.g. every cell of the RoI).
        vectors: ``(n, G, P, 2)`` the predicted direction to each of ``G`` keypoints per pixel
            (normalised here).
        valid: ``(n, P)`` bool, the pixels of the instance's mask.
        num_hypotheses: ``M`` pairs drawn per instance and keypoint.
        inlier_cos: a pixel votes for a hypothesis when the cosine between its vector and the
            direction to the hypothesis is at least this.
        generator: for the pair sampling (on the tensors' device; a fixed seed in tests / evaluation).

    Returns:
        ``hyp (n, G, M, 2)`` pixels (differentiable in ``vectors``), ``inlier_ratio (n, G, M)``
        in [0, 1] (the fraction of the mask that votes for each), ``ok (n, G, M)`` bool: a
        hypothesis from two distinct mask pixels with non-parallel vectors (an instance with
        fewer than two mask pixels has none).
    """
    n, G, P, _ = vectors.shape
    M = int(num_hypotheses)
    dev = points.device
    v = vectors / vectors.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    count = valid.sum(1)  # (n,)
    # M pairs of distinct mask pixels per instance and keypoint: ranks among the valid pixels
    u = torch.rand(n, G, M, 2, generator=generator, device=dev)
    c = count.view(n, 1, 1).clamp_min(1).to(u.dtype)
    r1 = (u[..., 0] * c).long().clamp_max(c.long() - 1)
    r2 = (u[..., 1] * (c - 1).clamp_min(1)).long()
    r2 = r2 + (r2 >= r1).long()  # a second pixel, distinct from the first
    r2 = torch.minimum(r2, (c.long() - 1).clamp_min(0))
    order = torch.argsort((~valid).to(torch.int8), dim=1, stable=True)  # valid pixels first, in order
    i1 = torch.gather(order[:, None].expand(n, G, P), 2, r1)
    i2 = torch.gather(order[:, None].expand(n, G, P), 2, r2)
    pts = points[:, None].expand(n, G, P, 2)
    p1 = torch.gather(pts, 2, i1[..., None].expand(n, G, M, 2))
    p2 = torch.gather(pts, 2, i2[..., None].expand(n, G, M, 2))
    d1 = torch.gather(v, 2, i1[..., None].expand(n, G, M, 2))
    d2 = torch.gather(v, 2, i2[..., None].expand(n, G, M, 2))
    hyp, ok = line_intersections(p1, d1, p2, d2)
    ok = ok & (count >= 2).view(n, 1, 1) & (i1 != i2)
    # votes: cos(v_p, h - p) >= inlier_cos over the mask pixels (no gradient through the count)
    with torch.no_grad():
        to_h = hyp.detach()[:, :, :, None] - points[:, None, None]  # (n, G, M, P, 2)
        cos = (to_h * v.detach()[:, :, None]).sum(-1) / to_h.norm(dim=-1).clamp_min(1e-9)
        votes = ((cos >= inlier_cos) & valid[:, None, None]).sum(-1).to(hyp.dtype)
        ratio = torch.where(ok, votes / c.to(hyp.dtype), torch.zeros_like(votes))
    return hyp, ratio, ok
