"""Validate a BOP dataset and summarise it.

    python -m datamodules.check --root PATH [--split test] [--out DIR] [--overlays N]

Checks the layout and every JSON of the split (through ``bop_io``, so a bad file is named with
the key at fault), that every annotated image exists and every object id is in
``models_info.json``; prints scenes, images, instances per object, targets and which
modalities exist (depth, masks, world poses); writes ``N`` PNG overlays (model points projected
with the GT pose, boxes, visible masks where present) into ``--out``. Works on splits with RGB
and GT only (LM-O's BOP19 test split has no depth and no masks). Exit status 1 on problems.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from . import bop_io
from .bop_scenes import LAYOUT, scan_split

__all__ = ["check_dataset", "main"]


def _colour(i: int) -> tuple[int, int, int]:
    rng = np.random.default_rng(i)
    return tuple(int(c) for c in rng.integers(64, 256, 3))


def _overlay(root: Path, sc, im_id: int, models: dict, out: Path) -> Path:
    img = cv2.imread(str(sc.path / sc.rgb_dir / f"{im_id:06d}{sc.rgb_ext[im_id]}"), cv2.IMREAD_COLOR)
    if img is None:
        raise bop_io.BOPFormatError(f"{sc.path / sc.rgb_dir / f'{im_id:06d}'}: unreadable image")
    K = sc.camera[im_id]["K"]
    canvas = img.copy()
    for gt_id, g in enumerate(sc.gt[im_id]):
        col = _colour(g["obj_id"])
        mpath = sc.path / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png"
        if mpath.is_file():
            m = cv2.imread(str(mpath), cv2.IMREAD_GRAYSCALE) > 127
            canvas[m] = (0.5 * canvas[m] + 0.5 * np.array(col)).astype(np.uint8)
        pts = models.get(g["obj_id"])
        if pts is not None:
            X = pts @ g["R"].T + g["t"]
            X = X[X[:, 2] > 0]
            uv = X[:, :2] / X[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
            for u, v in uv[:: max(1, len(uv) // 400)].astype(int):
                if 0 <= u < canvas.shape[1] and 0 <= v < canvas.shape[0]:
                    cv2.circle(canvas, (int(u), int(v)), 1, col, -1)
        if sc.info is not None:
            x, y, w, h = (int(v) for v in sc.info[im_id][gt_id]["bbox_visib"])
            if w > 0:
                cv2.rectangle(canvas, (x, y), (x + w - 1, y + h - 1), col, 1)
                cv2.putText(canvas, str(g["obj_id"]), (x, max(y - 3, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, 1)
    path = out / f"{sc.split}_{sc.scene_id:06d}_{im_id:06d}.png"
    cv2.imwrite(str(path), canvas)
    return path


def check_dataset(root: str | Path, split: str = "test", out: str | Path | None = None, overlays: int = 4, decode: bool = True) -> dict:
    """Validate ``root/split``; returns the summary (with a ``problems`` list). ``decode``:
    decode every RGB image it counts (a truncated PNG is a problem)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"--root {root} does not exist; expected a BOP dataset: {LAYOUT}")
    problems: list[str] = []
    models_dir = next((root / d for d in ("models_eval", "models") if (root / d / "models_info.json").is_file()), None)
    info = {}
    if models_dir is None:
        problems.append(f"no models_info.json in {root}/models_eval/ or {root}/models/")
    else:
        info = bop_io.load_models_info(models_dir / "models_info.json")
        for obj_id in info:
            if not (models_dir / f"obj_{obj_id:06d}.ply").is_file():
                problems.append(f"{models_dir / f'obj_{obj_id:06d}.ply'} is missing")
    scenes = scan_split(root, split)
    per_obj: Counter = Counter()
    n_images = n_inst = 0
    depth = masks = world = 0
    for sc in scenes:
        for im_id, gts in sc.gt.items():
            n_images += 1
            if im_id not in sc.rgb_ext:
                problems.append(f"{sc.path / sc.rgb_dir}: image {im_id:06d} of scene_gt.json is missing")
            elif decode:
                img_path = sc.path / sc.rgb_dir / f"{im_id:06d}{sc.rgb_ext[im_id]}"
                img = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
                if img is None or img.size == 0:
                    problems.append(f"{img_path}: not a readable image (truncated or corrupt)")
            if im_id not in sc.camera:
                problems.append(f"{sc.path / 'scene_camera.json'}: no entry for image {im_id}")
                continue
            if sc.info is not None and len(sc.info.get(im_id, [])) != len(gts):
                problems.append(f"{sc.path / 'scene_gt_info.json'}: image {im_id} has {len(sc.info.get(im_id, []))} entries for {len(gts)} instances")
            depth += (sc.path / "depth" / f"{im_id:06d}.png").is_file()
            world += "R_w2c" in sc.camera[im_id]
            masks += bool(gts) and (sc.path / "mask_visib" / f"{im_id:06d}_{0:06d}.png").is_file()
            for g in gts:
                n_inst += 1
                per_obj[g["obj_id"]] += 1
                if info and g["obj_id"] not in info:
                    problems.append(f"{sc.path / 'scene_gt.json'}: image {im_id}: obj_id {g['obj_id']} is not in models_info.json")
    targets = None
    tpath = root / "test_targets_bop19.json"
    if tpath.is_file():
        targets = bop_io.load_test_targets(tpath)
    summary = {
        "root": str(root),
        "split": split,
        "scenes": len(scenes),
        "images": n_images,
        "instances": n_inst,
        "instances_per_object": dict(sorted(per_obj.items())),
        "targets": None if targets is None else len(targets),
        "modalities": {"depth": f"{depth}/{n_images}", "mask_visib": f"{masks}/{n_images}", "world_poses": f"{world}/{n_images}", "scene_gt_info": f"{sum(s.info is not None for s in scenes)}/{len(scenes)} scenes"},
        "problems": problems,
        "overlays": [],
    }
    if out is not None and overlays > 0:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        models = {}
        if models_dir is not None:
            for obj_id in info:
                p = models_dir / f"obj_{obj_id:06d}.ply"
                if p.is_file():
                    models[obj_id] = np.asarray(bop_io.load_model(p).vertices)
        picks = [(sc, im) for sc in scenes for im in sorted(sc.gt) if im in sc.rgb_ext and im in sc.camera]
        step = max(1, len(picks) // overlays)
        for sc, im in picks[::step][:overlays]:
            summary["overlays"].append(str(_overlay(root, sc, im, models, out)))
    return summary


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m datamodules.check", description="Validate and summarise a BOP dataset.")
    p.add_argument("--root", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--out", default=None, help="folder for the PNG overlays")
    p.add_argument("--overlays", type=int, default=4)
    p.add_argument("--no-decode", action="store_true", help="do not decode every image (faster on large training splits)")
    a = p.parse_args(argv)
    try:
        s = check_dataset(a.root, a.split, a.out, a.overlays, decode=not a.no_decode)
    except (FileNotFoundError, bop_io.BOPFormatError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"{s['root']} [{s['split']}]: {s['scenes']} scenes, {s['images']} images, {s['instances']} instances, targets: {s['targets']}")
    print("instances per object: " + ", ".join(f"{k}: {v}" for k, v in s["instances_per_object"].items()))
    print("modalities: " + ", ".join(f"{k} {v}" for k, v in s["modalities"].items()))
    for o in s["overlays"]:
        print(f"overlay: {o}")
    if s["problems"]:
        print(f"{len(s['problems'])} problem(s):")
        for pr in s["problems"][:50]:
            print(f"  - {pr}")
        return 1
    print("ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
