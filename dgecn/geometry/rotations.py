"""Rotation representations: 6D (Zhou et al. 2019), unit quaternions, allocentric/egocentric.

Conventions
-----------
* Rotation matrices act on column vectors: ``x_cam = R @ x_model + t``.
* The 6D representation is the first two **columns** of ``R`` concatenated,
  ``(r11, r21, r31, r12, r22, r32)``; decoding uses Gram-Schmidt.
* Quaternions are ``(w, x, y, z)``, unit norm; ``matrix_to_quaternion`` returns ``w >= 0``.
* Allocentric rotation (GDR-Net, Kundu et al.): the object's rotation as seen by a camera
  that looks straight at the object's origin. ``R_ego = R_view(t) @ R_allo`` where
  ``R_view(t)`` is the smallest rotation taking the optical axis ``(0, 0, 1)`` to ``t/|t|``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ._checks import check_last_dims

__all__ = [
    "rot6d_to_matrix",
    "matrix_to_rot6d",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "view_rotation",
    "allocentric_to_egocentric",
    "egocentric_to_allocentric",
    "axis_angle_to_matrix",
]


def _any_perpendicular(v: torch.Tensor) -> torch.Tensor:
    """A unit vector perpendicular to unit vector ``v`` (*, 3): cross with the least-aligned axis."""
    idx = v.abs().argmin(dim=-1, keepdim=True)
    e = torch.zeros_like(v).scatter_(-1, idx, 1.0)
    return F.normalize(torch.linalg.cross(v, e, dim=-1), dim=-1)


def rot6d_to_matrix(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """6D rotation representation to rotation matrix by Gram-Schmidt.

    Args:
        x: ``(*, 6)``, the (unnormalised) first and second columns of ``R``.
        eps: below this norm the second column is taken as degenerate (parallel to the first
            or zero) and replaced by an arbitrary perpendicular, so the output is always a
            proper rotation.

    Returns:
        ``(*, 3, 3)`` rotation matrices, ``det = +1``.
    """
    check_last_dims("x", x, (6,))
    a1, a2 = x[..., :3], x[..., 3:]
    b1 = F.normalize(a1, dim=-1, eps=eps)
    a2_perp = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    norm = a2_perp.norm(dim=-1, keepdim=True)
    degenerate = norm < eps
    b2 = torch.where(degenerate, _any_perpendicular(b1), a2_perp / norm.clamp_min(eps))
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack((b1, b2, b3), dim=-1)


def matrix_to_rot6d(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix ``(*, 3, 3)`` to its 6D representation ``(*, 6)`` (first two columns)."""
    check_last_dims("R", R, (3, 3))
    return torch.cat((R[..., :, 0], R[..., :, 1]), dim=-1)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Quaternion ``(*, 4)`` as ``(w, x, y, z)`` (normalised here) to rotation ``(*, 3, 3)``."""
    check_last_dims("q", q, (4,))
    q = F.normalize(q, dim=-1)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Rotation ``(*, 3, 3)`` to unit quaternion ``(*, 4)`` ``(w, x, y, z)`` with ``w >= 0``.

    Shepperd's method: of the four algebraically equivalent formulas the one with the largest
    denominator is used, which is stable for every rotation including 180 degrees.
    """
    check_last_dims("R", R, (3, 3))
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # 4*w^2, 4*x^2, 4*y^2, 4*z^2
    sq = torch.stack(
        (1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22), dim=-1
    )
    r = torch.sqrt(sq.clamp_min(0.0))
    # candidate quaternions, each scaled by 2*(its largest component)
    cand = torch.stack(
        (
            torch.stack((sq[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]), -1),
            torch.stack((m[..., 2, 1] - m[..., 1, 2], sq[..., 1], m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]), -1),
            torch.stack((m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], sq[..., 2], m[..., 2, 1] + m[..., 1, 2]), -1),
            torch.stack((m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] + m[..., 1, 2], sq[..., 3]), -1),
        ),
        dim=-2,
    )  # (*, 4, 4)
    # only the best-conditioned candidate (largest r >= 1) is kept; the clamp keeps the
    # others finite so that gradients stay finite too
    cand = cand / (2.0 * r.clamp_min(0.1)[..., None])
    best = sq.argmax(dim=-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = F.normalize(q, dim=-1)
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues: rotation vector ``(*, 3)`` (axis * angle in radians) to ``(*, 3, 3)``."""
    check_last_dims("axis_angle", axis_angle, (3,))
    angle = axis_angle.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(half)/angle with its limit 1/2 at zero
    small = angle < 1e-6
    k = torch.where(small, 0.5 - angle**2 / 48.0, torch.sin(half) / angle.clamp_min(1e-12))
    q = torch.cat((torch.cos(half), axis_angle * k), dim=-1)
    return quaternion_to_matrix(q)


def view_rotation(t: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """The smallest rotation ``(*, 3, 3)`` taking the optical axis ``(0,0,1)`` to ``t/|t|``.

    Closed form ``I + [v]x + [v]x^2 / (1 + c)`` with ``v = z x d``, ``c = z . d``; smooth for
    every ``t`` with ``t_z > -|t|`` (i.e. not exactly behind the camera on the axis).

    Args:
        t: ``(*, 3)`` translation in metres (only its direction matters).
    """
    check_last_dims("t", t, (3,))
    d = t / t.norm(dim=-1, keepdim=True).clamp_min(eps)
    vx, vy = -d[..., 1], d[..., 0]  # v = (0,0,1) x d = (-d_y, d_x, 0)
    c = d[..., 2]
    zero = torch.zeros_like(c)
    V = torch.stack((zero, zero, vy, zero, zero, -vx, -vy, vx, zero), dim=-1).reshape(t.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=t.dtype, device=t.device).expand_as(V)
    return eye + V + (V @ V) / (1.0 + c).clamp_min(eps)[..., None, None]


def allocentric_to_egocentric(R_allo: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Allocentric rotation ``(*, 3, 3)`` and translation ``(*, 3)`` (metres) to egocentric ``R``."""
    check_last_dims("R_allo", R_allo, (3, 3))
    return view_rotation(t) @ R_allo


def egocentric_to_allocentric(R_ego: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Egocentric rotation ``(*, 3, 3)`` and translation ``(*, 3)`` (metres) to allocentric ``R``."""
    check_last_dims("R_ego", R_ego, (3, 3))
    return view_rotation(t).transpose(-1, -2) @ R_ego
