"""Object symmetries in the BOP convention (``models_info.json``), in metres."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from .rotations import axis_angle_to_matrix

__all__ = ["closest_symmetric_pose", "symmetry_transforms"]


def symmetry_transforms(
    discrete: torch.Tensor | None = None,
    continuous: Sequence[dict] | None = None,
    max_continuous_step: float = 0.01,
    dtype: torch.dtype = torch.float64,
) -> tuple[torch.Tensor, torch.Tensor]:
    """All symmetry transformations of an object, the identity included (as BOP's
    ``misc.get_symmetry_transformations``): discrete ones combined with a sampled continuous one.

    Args:
        discrete: ``(S_d, 4, 4)`` model-frame transforms, translation in metres.
        continuous: list of ``{"axis": (3,), "offset": (3,) metres}``; only the first is used.
        max_continuous_step: largest distance between neighbouring sampled continuous
            symmetries, as a fraction of the object diameter (BOP's ``max_sym_disc_step``):
            ``ceil(pi / max_continuous_step)`` rotations about the axis, identity included.

    Returns:
        ``R (S, 3, 3)`` and ``t (S, 3)`` metres such that ``R x + t`` maps the model onto itself.
    """
    Rs = [torch.eye(3, dtype=dtype)]
    ts = [torch.zeros(3, dtype=dtype)]
    if discrete is not None and len(discrete):
        T = torch.as_tensor(discrete, dtype=dtype).reshape(-1, 4, 4)
        Rs += list(T[:, :3, :3])
        ts += list(T[:, :3, 3])
    R_d, t_d = torch.stack(Rs), torch.stack(ts)
    if not continuous:
        return R_d, t_d
    sym = continuous[0]
    axis = torch.as_tensor(sym["axis"], dtype=dtype)
    axis = axis / axis.norm()
    offset = torch.as_tensor(sym.get("offset", (0.0, 0.0, 0.0)), dtype=dtype)
    steps = int(math.ceil(math.pi / max_continuous_step))
    angles = torch.arange(steps, dtype=dtype) * (2.0 * math.pi / steps)
    R_c = axis_angle_to_matrix(angles[:, None] * axis)  # (C, 3, 3)
    t_c = -(R_c @ offset) + offset  # rotation about the axis through `offset`
    # composition: first the discrete symmetry, then the continuous one
    R = (R_c[:, None] @ R_d[None]).reshape(-1, 3, 3)
    t = ((R_c[:, None] @ t_d[None, ..., None])[..., 0] + t_c[:, None]).reshape(-1, 3)
    return R, t


def closest_symmetric_pose(R: torch.Tensor, t: torch.Tensor, sym_R: torch.Tensor, sym_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The canonical one of a symmetric object's equivalent poses: of ``(R S_k, R s_k + t)``
    (each renders the same image), the one whose rotation is closest to the camera frame (the
    identity) in the Frobenius norm, i.e. the largest ``trace(R S_k)`` (a canonical pose in the sense of
    Pitteri et al. 2019, "On object symmetries and 6D pose estimation from images").

    Training targets made from the canonical pose (keypoints, coordinates) are a function of
    the image, whereas the raw GT pose of a symmetric object is one of several that look alike,
    which a regressor can only average; this choice depends on the view alone.

    Args:
        R: ``(..., 3, 3)``, t: ``(..., 3)`` metres: the model-to-camera pose.
        sym_R: ``(..., S, 3, 3)``, sym_t: ``(..., S, 3)`` metres: the object's symmetries
            ``x -> S_k x + s_k`` (identity included; padding with identities is harmless).

    Returns:
        ``R' (..., 3, 3)``, ``t' (..., 3)``: an equivalent pose (ADD-S to the input is 0).
    """
    RS = R[..., None, :, :] @ sym_R  # (..., S, 3, 3)
    k = RS.diagonal(dim1=-2, dim2=-1).sum(-1).argmax(-1)  # (...,): the largest trace
    R_out = torch.gather(RS, -3, k[..., None, None, None].expand(*k.shape, 1, 3, 3))[..., 0, :, :]
    s_k = torch.gather(sym_t, -2, k[..., None, None].expand(*k.shape, 1, 3))[..., 0, :]
    t_out = (R @ s_k[..., None])[..., 0] + t
    return R_out, t_out
