"""BPnP (Chen et al., CVPR 2020): a PnP solver with exact gradients through its optimum.

Forward: EPnP-RANSAC (OpenCV) initialises each pose and selects the inliers; then a batched
Levenberg-Marquardt in float64 minimises the weighted reprojection error on them,

    f(y; x) = 1/2 sum_i w_i |pi(R(r) X_i + t) - x_i|^2,   y = (r, t), r an axis-angle vector,

to convergence, so the returned pose satisfies the optimality condition ``df/dy = 0``.

Backward: the implicit function theorem on ``g(x, y) = df/dy = 0`` gives
``dy/dx = -(dg/dy)^-1 dg/dx``; for an upstream gradient ``v_y`` the gradients are
``dL/dx = -(dg/dx)^T (dg/dy)^-T v_y`` for ``x`` = the 2D points, the 3D points and the weights
(each computed by autograd on ``g``, never as a full Jacobian). The RANSAC inlier selection is a
fixed gate (no gradient), as in BPnP, which uses the solver's points as given.

With ``learn_weights=True`` a small per-hypothesis network predicts the weights ``w_i`` from the
hypothesis' position relative to its group's median and its confidence, so the pose loss
trains it through the solver.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..extractors.base import Correspondences
from ..geometry import axis_angle_to_matrix, project, transform
from .base import PnPHead, PoseEstimate
from .ransac_epnp import RansacParams, solve_ransac_epnp

__all__ = ["BPnP", "bpnp_solve", "levenberg_marquardt", "reprojection_residuals"]


def reprojection_residuals(y: torch.Tensor, x2d: torch.Tensor, x3d: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """``(N, P, 2)`` pixels: projection of ``x3d`` under ``y = (axis-angle, t)`` minus ``x2d``.

    ``y (N, 6)`` (radians, metres); ``x2d (N, P, 2)`` pixels; ``x3d (N, P, 3)`` metres; ``K (N, 3, 3)``.
    """
    R = axis_angle_to_matrix(y[:, :3])
    return project(transform(x3d, R, y[:, 3:]), K) - x2d


def _objective(y: torch.Tensor, x2d: torch.Tensor, x3d: torch.Tensor, w: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """``(N,)`` ``1/2 sum_i w_i |r_i|^2``."""
    return 0.5 * (w * reprojection_residuals(y, x2d, x3d, K).square().sum(-1)).sum(-1)


def levenberg_marquardt(
    y: torch.Tensor,
    x2d: torch.Tensor,
    x3d: torch.Tensor,
    w: torch.Tensor,
    K: torch.Tensor,
    max_iterations: int = 50,
    xtol: float = 1e-13,
) -> torch.Tensor:
    """Batched weighted LM on the reprojection error, run to convergence (use float64).

    Args:
        y: ``(N, 6)`` initial poses (axis-angle radians, t metres); x2d ``(N, P, 2)`` pixels;
            x3d ``(N, P, 3)`` metres; w ``(N, P)`` >= 0; K ``(N, 3, 3)``.
        max_iterations: upper bound on the iterations (the loop stops once every instance has
            converged).
        xtol: an instance has converged when its Gauss-Newton step is below
            ``xtol * (1 + |y|_inf)`` in every coordinate.

    Returns:
        ``(N, 6)`` the optimum, a stationary point of the objective to rounding (the implicit
        function theorem in the backward pass assumes ``df/dy = 0``).

    A step is accepted when the cost decreases or, near the optimum, when the decrease the
    quadratic model predicts is below the cost's own rounding (``64 eps cost``): there a cost
    comparison is noise, and rejecting on it stalls the iterate at a point that depends on the
    summation order of the BLAS kernel (a finite difference of the solver then measures that
    noise, not the gradient).
    """
    lam = torch.full((y.shape[0], 1, 1), 1e-3, dtype=y.dtype, device=y.device)
    eye = torch.eye(6, dtype=y.dtype, device=y.device)
    rounding = 64 * torch.finfo(y.dtype).eps
    active = torch.ones(y.shape[0], dtype=torch.bool, device=y.device)

    def res_one(yi, x2, x3, Ki):
        return reprojection_residuals(yi[None], x2[None], x3[None], Ki[None])[0].reshape(-1)

    jac = torch.func.vmap(torch.func.jacfwd(res_one))
    wr = w.repeat_interleave(2, dim=1)  # (N, 2P)
    cost = _objective(y, x2d, x3d, w, K)
    for _ in range(max_iterations):
        r = reprojection_residuals(y, x2d, x3d, K).reshape(y.shape[0], -1)  # (N, 2P)
        J = jac(y, x2d, x3d, K)  # (N, 2P, 6)
        JtW = J.transpose(1, 2) * wr[:, None]
        H = JtW @ J
        grad = (JtW @ r[..., None])[..., 0]
        step = torch.linalg.solve(H + lam * (H.diagonal(dim1=1, dim2=2)[..., None] * eye + 1e-12 * eye), -grad)
        predicted = -((grad * step).sum(-1) + 0.5 * (step[:, None] @ H @ step[..., None])[:, 0, 0])
        y_new = y + step
        cost_new = _objective(y_new, x2d, x3d, w, K)
        unresolved = predicted.abs() <= rounding * cost.abs().clamp_min(torch.finfo(y.dtype).tiny)
        better = active & torch.isfinite(cost_new) & ((cost_new <= cost) | unresolved)
        y = torch.where(better[:, None], y_new, y)
        cost = torch.where(better, cost_new, cost)
        lam = torch.where(better[:, None, None], lam * 0.1, lam * 10.0).clamp(1e-9, 1e9)
        small = step.abs().amax(-1) <= xtol * (1 + y.abs().amax(-1))
        active = active & ~(better & small) & torch.isfinite(y).all(-1)
        if not bool(active.any()):
            break
    return y


class _ImplicitPnP(torch.autograd.Function):
    """Identity on the solved pose ``y*``; backward by the implicit function theorem."""

    @staticmethod
    def forward(ctx, y_star, x2d, x3d, w, K, ok):  # noqa: D401 - autograd signature
        ctx.save_for_backward(y_star, x2d, x3d, w, K, ok)
        return y_star.clone()

    @staticmethod
    def backward(ctx, grad_y):
        y_star, x2d, x3d, w, K, ok = ctx.saved_tensors
        need = ctx.needs_input_grad
        with torch.enable_grad():
            y = y_star.detach().double().requires_grad_(True)
            xs = [t.detach().double().requires_grad_(bool(n)) for t, n in zip((x2d, x3d, w), need[1:4])]
            f = _objective(y, xs[0], xs[1], xs[2], K.double()).sum()
            g = torch.autograd.grad(f, y, create_graph=True)[0]  # (N, 6)
            H = torch.stack([torch.autograd.grad(g[:, j].sum(), y, retain_graph=True)[0] for j in range(6)], 1)  # (N, 6, 6)
            # a ridge relative to each coordinate's own curvature (rotation and translation differ
            # by ~100x): guards a singular H without biasing the gradient beyond ~1e-12
            diag = H.diagonal(dim1=1, dim2=2).abs()
            diag = diag.clamp_min(1e-12 * diag.amax(-1, keepdim=True)).clamp_min(1e-30)
            v = torch.linalg.solve((H + torch.diag_embed(1e-12 * diag)).transpose(1, 2), grad_y.double()[..., None])[..., 0]
            v = torch.where(ok[:, None], v, torch.zeros_like(v))
            inputs = [x for x in xs if x.requires_grad]
            grads = torch.autograd.grad((g * v.detach()).sum(), inputs, allow_unused=True) if inputs else []
        it = iter(grads)
        out = []
        for x, n in zip((x2d, x3d, w), need[1:4]):
            gx = next(it) if n else None
            out.append(None if gx is None else (-gx).to(x.dtype))
        return (None, *out, None, None)


def bpnp_solve(
    x2d: torch.Tensor,
    x3d: torch.Tensor,
    w: torch.Tensor,
    K: torch.Tensor,
    y_init: torch.Tensor,
    ok: torch.Tensor,
    max_iterations: int = 50,
) -> torch.Tensor:
    """Differentiable weighted-PnP optimum from an initial pose.

    Args:
        x2d: ``(N, P, 2)`` pixels; x3d: ``(N, P, 3)`` metres; w: ``(N, P)`` >= 0 (0 = unused);
        K: ``(N, 3, 3)``; y_init: ``(N, 6)`` (axis-angle radians, t metres); ok: ``(N,)`` bool,
        instances without a valid initialisation get no gradient; max_iterations: LM bound
        (it stops at convergence, see ``levenberg_marquardt``).

    Returns:
        ``(N, 6)`` the LM optimum (in the dtype of ``x2d``), differentiable in ``x2d``,
        ``x3d`` and ``w`` through the implicit function theorem.
    """
    with torch.no_grad():
        y = levenberg_marquardt(y_init.double(), x2d.double(), x3d.double(), w.double(), K.double(), max_iterations)
    return _ImplicitPnP.apply(y.to(x2d.dtype), x2d, x3d, w, K, ok)


class BPnP(PnPHead):
    """BPnP head: OpenCV initialisation, exact LM optimum, implicit-function gradients.

    Args:
        lm_iterations: the most LM iterations after the RANSAC initialisation (LM stops when
            converged, usually well before).
        gate_k: inliers = hypotheses whose residual under the initial pose is below
            ``max(min_threshold, gate_k * sigma)``, sigma estimated from the RANSAC inliers'
            median residual; 0 keeps every valid hypothesis (plain BPnP).
        learn_weights: predict per-hypothesis weights with a small network.
        hidden: width of that network.
        **ransac: fields of ``RansacParams`` for the initialisation.
    """

    differentiable = True

    def __init__(self, lm_iterations: int = 50, gate_k: float = 3.0, learn_weights: bool = False, hidden: int = 64, **ransac) -> None:
        super().__init__()
        self.lm_iterations, self.gate_k = lm_iterations, gate_k
        self.ransac = RansacParams(**ransac)
        self.weight_net = (
            nn.Sequential(nn.Linear(4, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))
            if learn_weights
            else None
        )
        if self.weight_net is not None:
            with torch.no_grad():  # start at weight ~ 0.88 everywhere
                self.weight_net[-1].weight.zero_()
                self.weight_net[-1].bias.fill_(2.0)

    def hypothesis_weights(self, corr: Correspondences) -> torch.Tensor:
        """``(N, G, M)`` solver weights: the confidence, times the network's output if learned."""
        w = corr.weight * corr.valid
        if self.weight_net is None:
            return w
        p = corr.normalized_x2d()
        med = p.masked_fill(~corr.valid[..., None], float("nan")).nanmedian(dim=2, keepdim=True).values.nan_to_num(0.0)
        d = p - med
        x = torch.cat((d, d.norm(dim=-1, keepdim=True), corr.weight[..., None]), -1)
        return w * torch.sigmoid(self.weight_net(x)[..., 0])

    @torch.no_grad()
    def _initialise(self, corr: Correspondences, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """RANSAC poses ``y (N, 6)``, success ``(N,)`` and the inlier gate ``(N, G*M)``."""
        import cv2

        N = corr.num_instances
        x2d = corr.x2d.detach().double().cpu().numpy().reshape(N, -1, 2)
        x3d = corr.x3d.detach().double().cpu().numpy().reshape(N, -1, 3)
        keep = (w > 0).cpu().numpy().reshape(N, -1)
        K = corr.K.detach().double().cpu().numpy()
        y = np.tile(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]), (N, 1))  # failures: a harmless pose, zero weights
        ok = np.zeros(N, dtype=bool)
        gate = np.zeros_like(keep)
        for i in range(N):
            m = keep[i]
            R, t, ok[i] = solve_ransac_epnp(x3d[i][m], x2d[i][m], K[i], self.ransac)
            if not ok[i]:
                continue
            y[i, :3] = cv2.Rodrigues(R)[0][:, 0]
            y[i, 3:] = t
            if self.gate_k <= 0:
                gate[i] = m
                continue
            proj = (x3d[i] @ R.T + t) @ K[i].T
            res = np.linalg.norm(proj[:, :2] / proj[:, 2:] - x2d[i], axis=1)
            core = m & (res < self.ransac.reprojection_error)
            sigma = float(np.median(res[core])) / 1.1774 if core.any() else self.ransac.reprojection_error
            gate[i] = m & (res < min(self.ransac.reprojection_error, max(self.ransac.min_threshold, self.gate_k * sigma)))
            if gate[i].sum() < self.ransac.min_inliers:
                gate[i] = core
        dev = corr.x2d.device
        return torch.as_tensor(y, device=dev), torch.as_tensor(ok, device=dev), torch.as_tensor(gate, device=dev)

    def forward(self, corr: Correspondences) -> PoseEstimate:
        N = corr.num_instances
        w = self.hypothesis_weights(corr)
        y0, ok, gate = self._initialise(corr, w.detach())
        wf = w.reshape(N, -1) * gate
        y = bpnp_solve(corr.x2d.reshape(N, -1, 2), corr.x3d.reshape(N, -1, 3), wf, corr.K, y0.to(corr.x2d.dtype), ok, self.lm_iterations)
        R = axis_angle_to_matrix(y[:, :3])
        t = y[:, 3:]
        valid = ok & torch.isfinite(y).all(-1) & (t[:, 2] > 0)
        return PoseEstimate(R=R, t=t, valid=valid)
