"""``Correspondences``: the single interface between correspondence extractors and PnP heads."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch

__all__ = ["Correspondences"]


@dataclass
class Correspondences:
    """2D-3D correspondence hypotheses of ``N`` object instances (DESIGN.md section 3).

    Sparse form (always present): ``G`` groups (e.g. keypoints) of ``M`` hypotheses each.

    Attributes:
        x2d: ``(N, G, M, 2)`` pixel hypotheses in the image described by ``K``.
        x3d: ``(N, G, M, 3)`` model-frame points in metres (a keypoint repeated, or a dense
            coordinate per hypothesis).
        weight: ``(N, G, M)`` confidences in [0, 1].
        valid: ``(N, G, M)`` bool; ``False`` marks padding or missing hypotheses, which every
            head must ignore.
        K: ``(N, 3, 3)`` intrinsics of the image ``x2d`` lives in.
        roi_center: ``(N, 2)`` pixels, centre of the square RoI (crop) of each instance.
        roi_scale: ``(N,)`` pixels, side of that RoI.
        obj_id: ``(N,)`` BOP object ids.
        feat: ``(N, G, M, F)`` per-hypothesis features or ``None``; for the sphere benchmark and
            DGECN ``F = 6``: camera-frame 3D point (metres, 0 where depth is unknown) + RGB [0,1].
        maps: ``(N, C, h, w)`` dense form for patch-reading heads, or ``None``.
        mask: ``(N, h, w)`` validity of ``maps``, or ``None``.
        surface: ``(N, 3, h, w)`` camera-frame points (metres) of the dense form's cells from the
            depth map (0 where unknown), or ``None``: the visible surface ``model.test_refine=icp``
            aligns the model with (cells outside ``mask`` are not the object's).
        site_out_res: nominal zoom-in resolution (pixels) for SITE translation decoding.
        inlier: ``(N, G, M)`` bool ground-truth inlier mask, or ``None``; only synthetic
            benchmarks know it (for ``pnp=oracle``), no real head may read it.
    """

    x2d: torch.Tensor
    x3d: torch.Tensor
    weight: torch.Tensor
    valid: torch.Tensor
    K: torch.Tensor
    roi_center: torch.Tensor
    roi_scale: torch.Tensor
    obj_id: torch.Tensor
    feat: torch.Tensor | None = None
    maps: torch.Tensor | None = None
    mask: torch.Tensor | None = None
    surface: torch.Tensor | None = None
    site_out_res: float = 64.0
    inlier: torch.Tensor | None = None

    def __post_init__(self) -> None:
        self.validate()

    @property
    def num_instances(self) -> int:
        return self.x2d.shape[0]

    @property
    def num_groups(self) -> int:
        return self.x2d.shape[1]

    @property
    def num_hypotheses(self) -> int:
        return self.x2d.shape[2]

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field whose shape breaks the contract."""
        if self.x2d.dim() != 4 or self.x2d.shape[-1] != 2:
            raise ValueError(f"Correspondences.x2d must be (N, G, M, 2), got {tuple(self.x2d.shape)}")
        N, G, M, _ = self.x2d.shape
        expect = {
            "x3d": (N, G, M, 3),
            "weight": (N, G, M),
            "valid": (N, G, M),
            "K": (N, 3, 3),
            "roi_center": (N, 2),
            "roi_scale": (N,),
            "obj_id": (N,),
        }
        for name, shape in expect.items():
            got = tuple(getattr(self, name).shape)
            if got != shape:
                raise ValueError(f"Correspondences.{name} must have shape {shape}, got {got}")
        if self.feat is not None and tuple(self.feat.shape[:3]) != (N, G, M):
            raise ValueError(f"Correspondences.feat must be (N, G, M, F) = ({N}, {G}, {M}, F), got {tuple(self.feat.shape)}")
        if self.inlier is not None and tuple(self.inlier.shape) != (N, G, M):
            raise ValueError(f"Correspondences.inlier must have shape {(N, G, M)}, got {tuple(self.inlier.shape)}")
        if self.maps is not None and self.maps.shape[0] != N:
            raise ValueError(f"Correspondences.maps must have N = {N} rows, got {tuple(self.maps.shape)}")
        if self.surface is not None:
            if self.surface.dim() != 4 or self.surface.shape[:2] != (N, 3):
                raise ValueError(f"Correspondences.surface must be (N, 3, h, w) with N = {N}, got {tuple(self.surface.shape)}")
            if self.mask is None or tuple(self.mask.shape) != (N, *self.surface.shape[2:]):
                raise ValueError(f"Correspondences.surface {tuple(self.surface.shape)} needs a mask of shape (N, h, w) = "
                                 f"{(N, *self.surface.shape[2:])}, got {None if self.mask is None else tuple(self.mask.shape)}")

    @staticmethod
    def stack(items: Sequence["Correspondences"]) -> "Correspondences":
        """Concatenate instances of several ``Correspondences`` (same ``G``, ``M``, ``F``)."""
        if not items:
            raise ValueError("Correspondences.stack needs at least one item")
        out = {}
        for f in fields(Correspondences):
            vals = [getattr(c, f.name) for c in items]
            if f.name == "site_out_res":
                if len(set(vals)) != 1:
                    raise ValueError(f"cannot stack Correspondences with different site_out_res {set(vals)}")
                out[f.name] = vals[0]
            elif vals[0] is None:
                out[f.name] = None
            else:
                out[f.name] = torch.cat(vals, dim=0)
        return Correspondences(**out)

    def normalized_x2d(self) -> torch.Tensor:
        """``(N, G, M, 2)`` hypotheses relative to the RoI: ``(x2d - roi_center) / roi_scale``."""
        return (self.x2d - self.roi_center[:, None, None]) / self.roi_scale[:, None, None, None]
