"""Benchmark of the BOP evaluator on a generated test set of LM-O's size.

    python -m datamodules.evaluate_bop_benchmark [--json PATH] [--keep DIR]

Generates (seeded, RGB-free) a BOP dataset the size of the LM-O BOP19 test split: 200 images,
8 objects (LM-O's ids, two of them symmetric: 10 with a discrete and 11 with a continuous
symmetry in ``models_info.json``) with ``models_eval``-sized meshes (about 2,500 vertices
each, like LM-O's), about 1,500 targets (up to 8 objects per image, some twice) and a results
CSV with about 1,640 estimates (every target instance with a noisy pose, plus extra
lower-scored ones). Then times ``evaluate_bop_results`` and prints the per-stage profile.
The target is under 30 s on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from . import bop_io
from .evaluate_bop import evaluate_bop_results

__all__ = ["make_bop_sized_set", "main"]

LMO_IDS = (1, 5, 6, 8, 9, 10, 11, 12)


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _small_rotation(rng: np.random.Generator, sigma: float) -> np.ndarray:
    aa = rng.normal(size=3) * sigma
    angle = np.linalg.norm(aa)
    if angle < 1e-12:
        return np.eye(3)
    k = aa / angle
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def make_bop_sized_set(root: Path, images: int = 200, seed: int = 0, vertices: int = 2500) -> dict:
    """Write the dataset and ``results.csv`` under ``root``; returns counts."""
    rng = np.random.default_rng(seed)
    models = root / "models_eval"
    info = {}
    for n, oid in enumerate(LMO_IDS):
        if oid == 11:  # a cylinder: continuous symmetry about z
            mesh = trimesh.creation.cylinder(radius=0.035, height=0.08, sections=vertices // 2)
        elif oid == 10:  # a box: 180-degree symmetry about z
            mesh = trimesh.creation.box(extents=(0.1, 0.06, 0.04))
            while len(mesh.vertices) * 4 < vertices * 1.5:
                mesh = mesh.subdivide()
        else:  # an ellipsoid (2,562 vertices at the default size, 10,242 at --vertices 10000)
            mesh = trimesh.creation.icosphere(subdivisions=4 if vertices < 6000 else 5)
            mesh.vertices *= np.array([0.04, 0.03, 0.025]) * (1 + 0.1 * n)
        bop_io.save_model(models / f"obj_{oid:06d}.ply", mesh)
        v = np.asarray(mesh.vertices)
        hull = np.asarray(mesh.convex_hull.vertices)
        d = float(np.max(np.linalg.norm(hull[:, None] - hull[None], axis=-1)))
        info[oid] = {"diameter": d, "min": v.min(0), "extents": v.max(0) - v.min(0), "symmetries_discrete": [], "symmetries_continuous": []}
    info[10]["symmetries_discrete"] = [np.block([[np.diag([-1.0, -1.0, 1.0]), np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])]
    info[11]["symmetries_continuous"] = [{"axis": np.array([0.0, 0.0, 1.0]), "offset": np.zeros(3)}]
    bop_io.save_models_info(models / "models_info.json", info)
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    scene = root / "test" / "000002"
    gt, cams, targets, rows = {}, {}, [], []
    for im in range(images):
        objs = list(rng.choice(LMO_IDS, size=int(rng.integers(6, 9)), replace=False))
        objs += [o for o in objs if rng.random() < 0.02]  # a few objects appear twice
        insts = []
        for oid in objs:
            t = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), rng.uniform(0.7, 1.2)])
            insts.append({"obj_id": int(oid), "R": _rotation(rng), "t": t})
        gt[im], cams[im] = insts, {"K": K, "depth_scale": 0.1}
        counts: dict[int, int] = {}
        for g in insts:
            counts[g["obj_id"]] = counts.get(g["obj_id"], 0) + 1
        targets += [{"scene_id": 2, "im_id": im, "obj_id": o, "inst_count": c} for o, c in sorted(counts.items())]
        for g in insts:
            if rng.random() < 0.05:  # a missed instance
                continue
            R = g["R"] @ _small_rotation(rng, 0.03)
            t = g["t"] + rng.normal(size=3) * 0.003
            rows.append(bop_io.BOPResult(2, im, g["obj_id"], float(rng.uniform(0.5, 1.0)), R, t, 0.05))
            if rng.random() < 0.15:  # a lower-scored duplicate
                rows.append(bop_io.BOPResult(2, im, g["obj_id"], float(rng.uniform(0.0, 0.4)), _rotation(rng), t + 0.05, 0.05))
    bop_io.save_scene_gt(scene / "scene_gt.json", gt)
    bop_io.save_scene_camera(scene / "scene_camera.json", cams)
    bop_io.save_test_targets(root / "test_targets_bop19.json", targets)
    bop_io.save_bop_results(root / "results.csv", rows)
    return {"images": images, "targets": len(targets), "instances": sum(t["inst_count"] for t in targets), "estimates": len(rows),
            "vertices": {oid: int(len(bop_io.load_model(models / f"obj_{oid:06d}.ply").vertices)) for oid in LMO_IDS}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    p.add_argument("--keep", default=None, help="generate the set into this directory (kept) instead of a temporary one")
    p.add_argument("--images", type=int, default=200)
    p.add_argument("--vertices", type=int, default=2500, help="about this many model points per object")
    p.add_argument("--workers", type=int, default=1, help="processes of evaluate_bop (--workers)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.keep or tmp)
        t0 = time.perf_counter()
        counts = make_bop_sized_set(root, a.images, vertices=a.vertices)
        t_gen = time.perf_counter() - t0
        stages: dict[str, float] = {}
        t0 = time.perf_counter()
        summary = evaluate_bop_results(root, root / "results.csv", "lmo", progress=False, timings=stages, workers=a.workers)
        total = time.perf_counter() - t0
    out = {
        "set": counts,
        "generate_s": round(t_gen, 2),
        "evaluate_s": round(total, 2),
        "workers": a.workers,
        "stages_s": {k: round(v, 3) for k, v in stages.items()},
        "mean_ad_0.1d": summary["mean"]["ad_0.1d"],
        "cpus": os.cpu_count(),
        "load_avg": [round(x, 2) for x in os.getloadavg()],
    }
    print(json.dumps(out, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
