"""Per-object facts every stage needs: model points, diameter, symmetry, keypoints (metres)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import torch


@dataclass(frozen=True)
class ObjectModel:
    """One object of a dataset.

    Attributes:
        obj_id: BOP ``obj_id``.
        points: ``(P, 3)`` model points in metres (BOP ``models_eval`` vertices).
        diameter: metres.
        symmetric: evaluate with ADD-S (the dataset's symmetric set, e.g. LM-O 10 and 11).
        sym_R: ``(S, 3, 3)`` symmetry rotations, identity first.
        sym_t: ``(S, 3)`` symmetry translations, metres.
        keypoints: ``(G, 3)`` 3D keypoints in metres (e.g. FPS), or ``None``.
        regions: ``(Q, 3)`` surface-region centres in metres (FPS; GDR-Net's region labels are
            the nearest centre of a surface point), or ``None``.
        name: human-readable name for tables.
    """

    obj_id: int
    points: torch.Tensor
    diameter: float
    symmetric: bool = False
    sym_R: torch.Tensor = field(default_factory=lambda: torch.eye(3)[None])
    sym_t: torch.Tensor = field(default_factory=lambda: torch.zeros(1, 3))
    keypoints: torch.Tensor | None = None
    regions: torch.Tensor | None = None
    name: str = ""

    def __post_init__(self) -> None:
        if self.points.dim() != 2 or self.points.shape[1] != 3:
            raise ValueError(f"object {self.obj_id}: points must be (P, 3), got {tuple(self.points.shape)}")
        if not self.diameter > 0:
            raise ValueError(f"object {self.obj_id}: diameter must be > 0 metres, got {self.diameter}")
        if self.sym_R.shape[1:] != (3, 3) or self.sym_t.shape != (self.sym_R.shape[0], 3):
            raise ValueError(f"object {self.obj_id}: sym_R must be (S, 3, 3) and sym_t (S, 3)")
        if self.regions is not None and (self.regions.dim() != 2 or self.regions.shape[1] != 3):
            raise ValueError(f"object {self.obj_id}: regions must be (Q, 3) centres, got {tuple(self.regions.shape)}")

    @property
    def label(self) -> str:
        return self.name or str(self.obj_id)


def stack_symmetries(objects: Mapping[int, ObjectModel], ids: Sequence[int]) -> tuple[torch.Tensor, torch.Tensor]:
    """``sym_R (O, S, 3, 3)`` and ``sym_t (O, S, 3)`` metres of the objects ``ids``, in that order,
    float32, padded to the largest ``S`` by repeating the identity (which changes neither a
    minimum over the symmetries nor the closest symmetric pose)."""
    S = max(objects[i].sym_R.shape[0] for i in ids)

    def pad(x: torch.Tensor, fill: torch.Tensor) -> torch.Tensor:
        return torch.cat((x.float(), fill.expand((S - x.shape[0],) + fill.shape[1:])), 0)

    return (torch.stack([pad(objects[i].sym_R, torch.eye(3)[None]) for i in ids]),
            torch.stack([pad(objects[i].sym_t, torch.zeros(1, 3)) for i in ids]))


class ObjectTable(torch.nn.Module):
    """Per-object tensors stacked for batched lookup by ``obj_id`` (moves with the module).

    Buffers: ``points (O, P, 3)`` loss points (each object's model points subsampled with a
    fixed stride to at most ``num_points``), ``sym_R (O, S, 3, 3)`` and ``sym_t (O, S, 3)``
    (padded by repeating the identity, which leaves a minimum unchanged), ``diameter (O,)``.
    """

    def __init__(self, objects: dict[int, ObjectModel], num_points: int = 500) -> None:
        super().__init__()
        if not objects:
            raise ValueError("ObjectTable needs at least one object")
        ids = sorted(objects)
        P = min(num_points, min(objects[i].points.shape[0] for i in ids))
        pts = []
        for i in ids:
            p = objects[i].points
            step = p.shape[0] / P
            pts.append(p[(torch.arange(P) * step).long()].float())
        sym_R, sym_t = stack_symmetries(objects, ids)
        self.register_buffer("points", torch.stack(pts))
        self.register_buffer("sym_R", sym_R)
        self.register_buffer("sym_t", sym_t)
        self.register_buffer("diameter", torch.tensor([objects[i].diameter for i in ids], dtype=torch.float32))
        lut = torch.full((max(ids) + 1,), -1, dtype=torch.long)
        lut[torch.tensor(ids)] = torch.arange(len(ids))
        self.register_buffer("lut", lut)
        self.has_symmetries = sym_R.shape[1] > 1

    def index(self, obj_id: torch.Tensor) -> torch.Tensor:
        """Row of each ``obj_id (N,)``; raises ``KeyError`` for unknown ids."""
        ok = (obj_id >= 0) & (obj_id < self.lut.numel())
        rows = torch.where(ok, self.lut[obj_id.clamp(0, self.lut.numel() - 1)], torch.full_like(obj_id, -1))
        if (rows < 0).any():
            raise KeyError(f"unknown object ids {obj_id[rows < 0].unique().tolist()}")
        return rows
