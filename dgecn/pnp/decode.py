"""From a learned head's raw outputs to an egocentric pose: the rotation parametrisation
(``pnp.rot6d=cols|rows``), the rotation prior (``pnp.rot_init=affine|none``) and the
translation (``pnp.translation=site|cluster|lsq|depth``).

* ``cols`` is Zhou et al.'s 6D representation, the first two columns of the allocentric
  rotation; ``rows`` its first two *rows* (``R = GramSchmidt(x)^T``). Under weak perspective
  the centroid offsets in the cluster frame are ``uv_g ~ a [r_1; r_2] X_g``: linear in the
  rows, not in the columns.
* ``affine``: that linear relation solved by weighted least squares, ``B = (sum w uv X^T)
  (sum w X X^T)^-1``, gives the weak-perspective rotation; the head regresses a correction of
  its 6D form (``none``: the head regresses the 6D vector on its own from an identity bias).
* ``site``: GDR-Net's scale-invariant translation relative to the RoI. ``cluster``: relative
  to the cluster frame, the object's mean group point at virtual normalised coordinates
  ``offset + delta_xy spread`` and depth ``exp(delta_z) rho sqrt(2/3) / spread`` (an isotropic
  point set's RMS projected radius). ``lsq``: given ``R``, the translation is linear in the
  centroids (two equations per group, three unknowns) and is solved in closed form, twice
  (the allocentric view rotation depends on it).

In the ``cluster`` and ``lsq`` modes the allocentric rotation is relative to the ray through
the object's mean group point, not its origin (identical for objects centred on their
keypoints).
"""

from __future__ import annotations

import torch

from ..extractors.base import Correspondences
from ..geometry import matrix_to_rot6d, rot6d_to_matrix, site_decode, view_rotation
from .clusters import ClusterFrame, weighted_median

__all__ = [
    "ROT6D", "TRANSLATIONS", "ROT_INITS", "affine_rotation", "decode_pose", "depth_translation", "lsq_translation", "rot6d_decode",
    "rot6d_encode", "surface_depth",
]

ROT6D = ("cols", "rows")
TRANSLATIONS = ("site", "cluster", "lsq", "depth")
ROT_INITS = ("affine", "none")


def check_choice(option: str, value: str, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"pnp.{option} must be one of {choices}, got {value!r}")
    return value


def rot6d_decode(x: torch.Tensor, mode: str) -> torch.Tensor:
    """``(*, 6)`` -> rotation ``(*, 3, 3)``; ``mode`` ``"cols"`` or ``"rows"`` (see module docstring)."""
    R = rot6d_to_matrix(x)
    return R if mode == "cols" else R.transpose(-1, -2)


def rot6d_encode(R: torch.Tensor, mode: str) -> torch.Tensor:
    """Inverse of ``rot6d_decode``: ``(*, 3, 3)`` -> ``(*, 6)``."""
    return matrix_to_rot6d(R if mode == "cols" else R.transpose(-1, -2))


def affine_rotation(frame: ClusterFrame, ridge: float = 1e-3) -> torch.Tensor:
    """``(N, 2, 3)`` the weak-perspective fit ``uv_g ~ B X_g`` in the cluster frame.

    Its rows are about ``a r_1`` and ``a r_2`` of the allocentric rotation (``a > 0`` the
    scale). A ridge of ``ridge x trace / 3`` keeps degenerate (planar, < 3 groups) sets finite.
    """
    w = frame.group_weight[..., None]  # (N, G, 1)
    A = (frame.uv * w).transpose(1, 2) @ frame.X  # (N, 2, 3)
    S = (frame.X * w).transpose(1, 2) @ frame.X  # (N, 3, 3)
    eye = torch.eye(3, dtype=S.dtype, device=S.device)
    tr = S.diagonal(dim1=1, dim2=2).sum(-1)[:, None, None].clamp_min(1e-12)
    return torch.linalg.solve(S + ridge * tr / 3 * eye, A.transpose(1, 2)).transpose(1, 2)


def affine_rot6d(frame: ClusterFrame, mode: str) -> torch.Tensor:
    """``(N, 6)`` the affine rotation prior in the 6D form of ``mode``, detached from nothing
    (it is differentiable in the centroids)."""
    B = affine_rotation(frame)
    B = B / B.norm(dim=-1).mean(-1).clamp_min(1e-9)[:, None, None]
    rows = B.flatten(1)  # (r1, r2)
    return rows if mode == "rows" else rot6d_encode(rot6d_decode(rows, "rows"), "cols")


def _cluster_point(delta: torch.Tensor, frame: ClusterFrame) -> torch.Tensor:
    """``(N, 3)`` camera-frame metres of the mean group point from ``delta (N, 3)``."""
    a = frame.offset + delta[:, :2] * frame.spread[:, None]
    depth = torch.exp(delta[:, 2].clamp(-5, 5)) * frame.depth
    p_virtual = torch.cat((a, torch.ones_like(a[:, :1])), -1) * depth[:, None]
    return (frame.V @ p_virtual[..., None])[..., 0]


def lsq_translation(R: torch.Tensor, frame: ClusterFrame, K: torch.Tensor, t_prev: torch.Tensor, ridge: float = 1e-6) -> torch.Tensor:
    """The translation ``(N, 3)`` metres that best explains the centroids given ``R (N, 3, 3)``.

    With ``q_g = K^-1 [c_g, 1]`` and ``p_g = R X_g``, ``q_x (p_z + t_z) = p_x + t_x`` (and the
    same for ``y``) is linear in ``t``; the group-weighted normal equations are solved with a
    ridge toward ``t_prev`` (``ridge x`` their trace), which keeps a single-group instance
    finite. A solution behind the camera falls back to ``t_prev``.
    """
    ray = torch.cat((frame.centroid, torch.ones_like(frame.centroid[..., :1])), -1)
    q = ray @ torch.linalg.inv(K).transpose(1, 2)
    q = q[..., :2] / q[..., 2:]  # (N, G, 2)
    p = frame.x3d @ R.transpose(1, 2)  # (N, G, 3)
    w = frame.group_weight  # (N, G)
    zero, one = torch.zeros_like(q[..., 0]), torch.ones_like(q[..., 0])
    # two rows per group: [1, 0, -q_x] t = q_x p_z - p_x ; [0, 1, -q_y] t = q_y p_z - p_y
    Ax = torch.stack((one, zero, -q[..., 0]), -1)
    Ay = torch.stack((zero, one, -q[..., 1]), -1)
    A = torch.cat((Ax, Ay), 1)  # (N, 2G, 3)
    b = torch.cat((q[..., 0] * p[..., 2] - p[..., 0], q[..., 1] * p[..., 2] - p[..., 1]), 1)  # (N, 2G)
    ww = torch.cat((w, w), 1)
    H = (A * ww[..., None]).transpose(1, 2) @ A
    g = ((A * ww[..., None]).transpose(1, 2) @ b[..., None])[..., 0]
    lam = ridge * H.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1e-12)
    eye = torch.eye(3, dtype=H.dtype, device=H.device)
    t = torch.linalg.solve(H + lam[:, None, None] * eye, (g + lam[:, None] * t_prev)[..., None])[..., 0]
    ok = torch.isfinite(t).all(-1) & (t[:, 2] > 1e-3)
    return torch.where(ok[:, None], t, t_prev)


def surface_depth(corr: Correspondences) -> tuple[torch.Tensor, torch.Tensor]:
    """The median camera-frame depth ``(N,)`` metres of the hypotheses' 3D points (``feat[..., 2]``,
    the visible surface the extractor's cells see), over every valid hypothesis with a known
    depth (> 0), and ``known (N,)`` bool: instances with at least one such point."""
    if corr.feat is None or corr.feat.shape[-1] < 3:
        raise ValueError(
            "pnp.translation=depth reads the hypotheses' camera-frame 3D points (Correspondences.feat[..., :3]); this extractor gives "
            f"{None if corr.feat is None else tuple(corr.feat.shape)}. Use pnp.translation=lsq"
        )
    N = corr.num_instances
    z = corr.feat[..., 2].reshape(N, -1)
    ok = (corr.valid.reshape(N, -1) & (z > 0)).to(z.dtype)
    return weighted_median(z.detach()[..., None], ok)[:, 0], ok.sum(1) > 0


def depth_translation(R: torch.Tensor, t: torch.Tensor, delta_z: torch.Tensor, corr: Correspondences, frame: ClusterFrame) -> torch.Tensor:
    """The translation ``(N, 3)`` metres on the ray of ``t``'s mean group point, at the depth
    ``surface_depth + delta_z x rho`` (``delta_z (N,)``: the regressed offset from the visible
    surface to the mean group point, in units of the group points' RMS radius). Scaling along
    the ray keeps the allocentric-to-egocentric view rotation, so ``R`` holds. Instances
    without a known depth (or a solution behind the camera) keep ``t``."""
    z_s, known = surface_depth(corr)
    Xm = (R @ frame.X_mean[..., None])[..., 0]
    p = t + Xm
    z = z_s + delta_z.clamp(-5, 5) * frame.rho
    ok = known & (z > 1e-3) & (p[:, 2] > 1e-3)
    scale = torch.where(ok, z / p[:, 2].clamp_min(1e-3), torch.ones_like(z))
    return p * scale[:, None] - Xm


def decode_pose(
    rot6d: torch.Tensor, delta: torch.Tensor, corr: Correspondences, frame: ClusterFrame, rot6d_mode: str, translation: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Raw ``rot6d (N, 6)`` (allocentric, ``rot6d_mode``) and ``delta (N, 3)`` to an egocentric
    ``R (N, 3, 3)`` and ``t (N, 3)`` metres (``delta`` is unused by ``lsq``; ``depth`` reads its
    last entry)."""
    R_allo = rot6d_decode(rot6d, rot6d_mode)
    if translation == "site":
        t = site_decode(delta, corr.K, corr.roi_center, corr.roi_scale, corr.site_out_res)
        return view_rotation(t) @ R_allo, t
    p = _cluster_point(delta if translation == "cluster" else torch.zeros_like(delta), frame)
    R = view_rotation(p) @ R_allo
    t = p - (R @ frame.X_mean[..., None])[..., 0]
    if translation == "cluster":
        return R, t
    for _ in range(2):  # the view rotation depends on t: solve, update it, solve again
        t = lsq_translation(R, frame, corr.K, t)
        p = t + (R @ frame.X_mean[..., None])[..., 0]
        R = view_rotation(p) @ R_allo
    t = lsq_translation(R, frame, corr.K, t)
    if translation == "depth":
        t = depth_translation(R, t, delta[:, 2], corr, frame)
    return R, t
