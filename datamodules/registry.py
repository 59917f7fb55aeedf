"""``ObjectRegistry``: the per-object facts of a BOP dataset (DESIGN.md section 2), in metres.

From ``models_eval/`` (falling back to ``models/``): model points (the vertices), diameter,
symmetries (discrete + sampled continuous, from ``models_info.json``), FPS keypoints (``G``
surface points + the bounding-box centre) and ``R`` FPS surface-region centres, both cached
beside the models in ``keypoints_fps.json`` (millimetres, keyed by count) so that every run
and every process uses the same points.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import torch

from dgecn.geometry import farthest_point_sampling, symmetry_transforms
from dgecn.objects import ObjectModel

from . import bop_io

log = logging.getLogger(__name__)

__all__ = ["ObjectRegistry"]

CACHE_NAME = "keypoints_fps.json"


class ObjectRegistry:
    """Objects of one dataset.

    Args:
        root: dataset root (holding ``models_eval/`` or ``models/``).
        obj_ids: the objects to load (default: every object in ``models_info.json``).
        symmetric: ids evaluated with ADD-S; ``None`` = every object with a symmetry in
            ``models_info.json`` (BOP's own list).
        names: optional ``obj_id -> name`` for tables.
        num_keypoints: FPS surface keypoints ``G`` (the centre is appended: ``G + 1`` points).
        num_regions: FPS surface-region centres.
        max_continuous_step: sampling of continuous symmetries (fraction of the diameter).

    Attributes:
        objects: ``{obj_id: ObjectModel}`` (``keypoints`` = the ``G + 1`` keypoints,
            ``regions`` = the ``num_regions`` centres, metres).
        models_dir: the folder read.
    """

    def __init__(
        self,
        root: str | Path,
        obj_ids: Iterable[int] | None = None,
        symmetric: Iterable[int] | None = None,
        names: dict[int, str] | None = None,
        num_keypoints: int = 8,
        num_regions: int = 64,
        max_continuous_step: float = 0.01,
    ) -> None:
        root = Path(root)
        for sub in ("models_eval", "models"):
            if (root / sub / "models_info.json").is_file():
                self.models_dir = root / sub
                break
        else:
            raise FileNotFoundError(
                f"no models_info.json under {root}/models_eval/ or {root}/models/: expected the BOP layout "
                "<root>/models_eval/{models_info.json, obj_XXXXXX.ply}"
            )
        if self.models_dir.name == "models":
            log.warning("%s has no models_eval/: using %s for the model points", root, self.models_dir)
        info = bop_io.load_models_info(self.models_dir / "models_info.json")
        ids = sorted(info) if obj_ids is None else [int(i) for i in obj_ids]
        missing = [i for i in ids if i not in info]
        if missing:
            raise ValueError(f"object id(s) {missing} not in {self.models_dir / 'models_info.json'} (it has {sorted(info)})")
        if symmetric is None:
            sym_set = {i for i in ids if len(info[i]["symmetries_discrete"]) or info[i]["symmetries_continuous"]}
        else:
            sym_set = {int(i) for i in symmetric}
        self.num_keypoints, self.num_regions = int(num_keypoints), int(num_regions)
        cache = self._load_cache()
        self.objects: dict[int, ObjectModel] = {}
        self.info = {i: info[i] for i in ids}
        dirty = False
        for i in ids:
            mesh = bop_io.load_model(self.models_dir / f"obj_{i:06d}.ply")
            pts = torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)
            key = str(i)
            entry = cache.get(key, {})
            kp_key, rg_key = f"fps{self.num_keypoints}", f"regions{self.num_regions}"
            if kp_key not in entry or rg_key not in entry:
                entry[kp_key] = (farthest_point_sampling(pts.double(), self.num_keypoints).numpy() * 1000.0).tolist()
                entry[rg_key] = (farthest_point_sampling(pts.double(), self.num_regions, start="first").numpy() * 1000.0).tolist()
                cache[key] = entry
                dirty = True
            centre = info[i]["min"] + info[i]["extents"] / 2.0 if "min" in info[i] else pts.double().mean(0).numpy()
            kp = np.concatenate((np.asarray(entry[kp_key]) / 1000.0, np.asarray(centre)[None]), 0)
            disc = torch.as_tensor(info[i]["symmetries_discrete"], dtype=torch.float64)
            sym_R, sym_t = symmetry_transforms(disc, info[i]["symmetries_continuous"], max_continuous_step)
            self.objects[i] = ObjectModel(
                obj_id=i,
                points=pts,
                diameter=float(info[i]["diameter"]),
                symmetric=i in sym_set,
                sym_R=sym_R.float(),
                sym_t=sym_t.float(),
                keypoints=torch.as_tensor(kp, dtype=torch.float32),
                regions=torch.as_tensor(np.asarray(entry[rg_key]) / 1000.0, dtype=torch.float32),
                name=(names or {}).get(i, ""),
            )
        if dirty:
            self._save_cache(cache)

    def _load_cache(self) -> dict:
        path = self.models_dir / CACHE_NAME
        if not path.is_file():
            return {}
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            log.warning("%s is corrupt: recomputing the FPS keypoints", path)
            return {}

    def _save_cache(self, cache: dict) -> None:
        path = self.models_dir / CACHE_NAME
        try:
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(cache))
            tmp.replace(path)
        except OSError as e:  # a read-only dataset: keep the points in memory only
            log.warning("cannot write the keypoint cache %s (%s); it is recomputed next time", path, e)

    @property
    def obj_ids(self) -> list[int]:
        return sorted(self.objects)

    def __getitem__(self, obj_id: int) -> ObjectModel:
        if obj_id not in self.objects:
            raise KeyError(f"object {obj_id} is not in this dataset's registry (objects {self.obj_ids})")
        return self.objects[obj_id]

    def mesh(self, obj_id: int):
        """The object's ``models/`` mesh (metres, with its colours if any) for rendering."""
        path = self.models_dir.parent / "models" / f"obj_{obj_id:06d}.ply"
        return bop_io.load_model(path if path.is_file() else self.models_dir / f"obj_{obj_id:06d}.ply")
