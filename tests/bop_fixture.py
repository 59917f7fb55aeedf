"""A tiny RGB-free BOP dataset (models_eval, models_info, scene_gt, scene_camera, targets)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh

from datamodules import bop_io

K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])


def rot_z(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def make_tiny_bop(root: Path) -> dict:
    """LM-O-like ids: object 1 (an asymmetric box, 'ape') and 10 (a cylinder, symmetric 'eggbox').
    Scene 2 with images 0 and 1, one instance of each object per image."""
    models = root / "models_eval"
    box = trimesh.creation.box(extents=(0.08, 0.05, 0.03))
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.06, sections=64)
    bop_io.save_model(models / "obj_000001.ply", box)
    bop_io.save_model(models / "obj_000010.ply", cyl)
    info = {}
    for oid, mesh in ((1, box), (10, cyl)):
        v = np.asarray(mesh.vertices)
        d = float(np.max(np.linalg.norm(v[:, None] - v[None], axis=-1)))
        info[oid] = {"diameter": d, "min": v.min(0), "extents": v.max(0) - v.min(0), "symmetries_discrete": [], "symmetries_continuous": []}
    info[10]["symmetries_continuous"] = [{"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)}]
    bop_io.save_models_info(models / "models_info.json", info)
    sdir = root / "test" / "000002"
    gt = {
        0: [{"obj_id": 1, "R": rot_z(0.3), "t": np.array([0.05, 0.0, 0.8])}, {"obj_id": 10, "R": np.eye(3), "t": np.array([-0.1, 0.05, 0.9])}],
        1: [{"obj_id": 1, "R": rot_z(-0.5), "t": np.array([0.0, 0.02, 0.7])}, {"obj_id": 10, "R": rot_z(1.0), "t": np.array([0.1, -0.05, 1.0])}],
    }
    bop_io.save_scene_gt(sdir / "scene_gt.json", gt)
    bop_io.save_scene_camera(sdir / "scene_camera.json", {i: {"K": K, "depth_scale": 0.1} for i in gt})
    bop_io.save_test_targets(
        root / "test_targets_bop19.json",
        [{"scene_id": 2, "im_id": i, "obj_id": o, "inst_count": 1} for i in gt for o in (1, 10)],
    )
    return {"gt": gt, "info": info}
