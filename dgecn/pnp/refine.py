"""``pnp.refine=gn``: Levenberg-Marquardt (damped Gauss-Newton) on the robust centroids, from a
learned head's pose, at test time.

The objective is ``1/2 sum_g w_g |pi(R X_g + t) - c_g|^2`` over the ``G`` cluster centroids
``c_g`` with the inverse-variance group weights of ``ClusterFrame.group_weight``: the
maximum-likelihood pose when each centroid is the mean of its inliers. A learned head only has
to land in the solver's basin (measured: starts up to about 30 degrees / 0.5 m off converge).

``differentiable=True`` returns the optimum through the implicit function theorem (``bpnp_solve``):
exact gradients to the centroids, hence to the hypotheses and an extractor in front of them;
none to the head's own regression, which the solver's optimum does not depend on. That is why
the learned heads refine only outside training (unrolled Gauss-Newton in training was unstable
on the sphere benchmark).
"""

from __future__ import annotations

import torch

from ..geometry import axis_angle_to_matrix, matrix_to_quaternion
from .bpnp import bpnp_solve, levenberg_marquardt
from .clusters import ClusterFrame

__all__ = ["REFINES", "matrix_to_axis_angle", "refine_on_centroids"]

REFINES = ("none", "gn")


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation ``(*, 3, 3)`` to axis-angle ``(*, 3)`` radians (angle in ``[0, pi]``)."""
    q = matrix_to_quaternion(R)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    return torch.where(s > 1e-12, v / s.clamp_min(1e-12) * angle, 2 * v)


def refine_on_centroids(
    R: torch.Tensor, t: torch.Tensor, frame: ClusterFrame, K: torch.Tensor, iterations: int = 10, differentiable: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Refine ``R (N, 3, 3)``, ``t (N, 3)`` metres on the centroids of ``frame``.

    Returns:
        ``R``, ``t`` refined and ``ok (N,)``: instances with at least 3 groups, a finite result
        in front of the camera whose reprojection cost did not grow; the others keep the head's
        pose.
    """
    w = frame.group_weight
    ok = (frame.gvalid.sum(1) >= 3) & (t[:, 2] > 0)
    y0 = torch.cat((matrix_to_axis_angle(R.detach()), t.detach()), -1)
    if differentiable:
        y = bpnp_solve(frame.centroid, frame.x3d, w, K, y0, ok, iterations)
    else:
        with torch.no_grad():
            y = levenberg_marquardt(y0.double(), frame.centroid.double(), frame.x3d.double(), w.double(), K.double(), iterations).to(t.dtype)
    R_new, t_new = axis_angle_to_matrix(y[:, :3]), y[:, 3:]
    ok = ok & torch.isfinite(y).all(-1) & (t_new[:, 2] > 0)
    R_out = torch.where(ok[:, None, None], R_new, R)
    t_out = torch.where(ok[:, None], t_new, t)
    return R_out, t_out, ok
