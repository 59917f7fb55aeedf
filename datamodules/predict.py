"""``predict.py``: poses for new images from a trained image model's checkpoint.

    python predict.py ckpt_path=RUN/checkpoints/last.ckpt input=IMAGE_OR_DIR camera=K.json
    python predict.py ckpt_path=... input=BOP_ROOT [split=test]      # cameras from scene_camera.json

The model is rebuilt from the training run's own config (``RUN/.hydra/config.yaml``, next to
``checkpoints/``), so no model/extractor/pnp option has to be repeated, and loaded strictly.
Per image it writes ``<name>.json`` (``{"image", "scene_id", "im_id", "poses": [{"obj_id",
"R" (3x3), "t" (metres), "score"}]}``) and ``<name>_overlay.png`` (each object's model points
projected with its pose); at the end one ``results.csv`` in the BOP format (millimetres, as
``dgecn-evaluate-bop`` reads it). With a BOP root the CSV's scene/image ids are the dataset's,
so ``dgecn-evaluate-bop --root BOP_ROOT --results results.csv`` scores it directly.

Bad input gets a clear error: a file that is not an image (reported, the other images are
still processed, exit status 1), a missing camera, a checkpoint of a model that does not
estimate poses from images.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from omegaconf import OmegaConf, open_dict

from . import bop_io

log = logging.getLogger(__name__)

__all__ = ["ImageItem", "find_images", "load_camera", "load_run_model", "predict"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass
class ImageItem:
    path: Path
    K: np.ndarray
    scene_id: int
    im_id: int
    name: str


def load_camera(path: str | Path) -> np.ndarray:
    """``(3, 3)`` intrinsics from a JSON file: BOP's ``camera.json`` (``fx, fy, cx, cy``) or
    ``{"K": [9 values or 3x3]}``."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"camera={path}: no such file (a JSON with fx, fy, cx, cy or K)")
    try:
        cam = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"camera={path}: not valid JSON ({e})") from None
    if isinstance(cam, dict) and "K" in cam:
        K = np.asarray(cam["K"], dtype=np.float64).reshape(-1)
        if K.size != 9:
            raise ValueError(f"camera={path}: K must have 9 values, got {K.size}")
        return K.reshape(3, 3)
    if isinstance(cam, dict) and all(k in cam for k in ("fx", "fy", "cx", "cy")):
        return np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]], dtype=np.float64)
    raise ValueError(f"camera={path}: expected fx, fy, cx, cy (BOP camera.json) or K, got keys {sorted(cam) if isinstance(cam, dict) else type(cam).__name__}")


def find_images(input_path: str | Path, camera: str | Path | None, split: str = "test") -> list[ImageItem]:
    """The images to process: one file, a folder of images, or a BOP root's ``split``."""
    p = Path(input_path)
    if not p.exists():
        raise FileNotFoundError(f"input={input_path}: no such file or folder")
    if p.is_dir() and (p / split).is_dir() and any(d.name.isdigit() for d in (p / split).iterdir()):
        from .bop_scenes import scan_split

        items = []
        for sc in scan_split(p, split):
            for im_id in sorted(sc.camera):
                if im_id in sc.rgb_ext:
                    path = sc.path / sc.rgb_dir / f"{im_id:06d}{sc.rgb_ext[im_id]}"
                    items.append(ImageItem(path, np.asarray(sc.camera[im_id]["K"], dtype=np.float64), sc.scene_id, im_id, f"{sc.scene_id:06d}_{im_id:06d}"))
        return items
    files = [p] if p.is_file() else sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise FileNotFoundError(f"input={input_path}: no images ({', '.join(IMAGE_SUFFIXES)}) and not a BOP root with a {split}/ split")
    if camera is None:
        raise ValueError(f"input={input_path} is not a BOP root: pass camera=K.json (fx, fy, cx, cy or K) for its images")
    K = load_camera(camera)
    return [ImageItem(f, K, 0, i, f.stem) for i, f in enumerate(files)]


def load_run_model(ckpt_path: str | Path) -> tuple[Any, Any]:
    """The model of a training run, rebuilt from its ``.hydra/config.yaml`` and its checkpoint.

    Returns ``(model, datamodule)`` (the datamodule gives the objects' models for overlays).
    """
    from hydra.utils import instantiate

    from dgecn.run import check_checkpoint

    ckpt = check_checkpoint(ckpt_path)
    run_dir = ckpt.resolve().parent.parent
    cfg_path = run_dir / ".hydra" / "config.yaml"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"ckpt_path={ckpt_path}: {cfg_path} is missing (train.py writes it next to checkpoints/; it rebuilds the model)")
    cfg = OmegaConf.load(cfg_path)
    with open_dict(cfg):
        cfg.paths.output_dir = str(run_dir)
    target = str(cfg.model.get("_target_", ""))
    state = torch.load(ckpt, map_location="cpu", weights_only=True)
    if not target.endswith("DGECN"):
        raise ValueError(f"ckpt_path={ckpt_path}: a checkpoint of {target} ({state.get('dgecn_parts')}); predict needs a model that "
                         "estimates poses from images (model=dgecn)")
    dm = instantiate(cfg.data)
    model = instantiate(cfg.model, _partial_=True)(objects=dm.objects, image_width=getattr(dm, "image_width", 640.0))
    model.on_load_checkpoint(state)
    model.load_state_dict(state["state_dict"])
    model.test_instances = "pred"  # no GT, no detections file: the instances the network finds
    return model.eval(), dm


def _read_rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        raise ValueError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


def _overlay(rgb: np.ndarray, K: np.ndarray, poses: list[dict], objects: dict) -> np.ndarray:
    canvas = cv2.cvtColor((rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
    for p in poses:
        o = objects.get(p["obj_id"])
        if o is None:
            continue
        X = o.points.double().numpy() @ np.asarray(p["R"]).T + np.asarray(p["t"])
        X = X[X[:, 2] > 1e-6]
        uv = (X @ K.T)[:, :2] / (X @ K.T)[:, 2:]
        for u, v in uv[:: max(1, len(uv) // 500)].astype(int):
            if 0 <= u < canvas.shape[1] and 0 <= v < canvas.shape[0]:
                cv2.circle(canvas, (int(u), int(v)), 1, (0, 0, 255), -1)
    return canvas


@torch.no_grad()
def predict(ckpt_path: str | Path, input_path: str | Path, out_dir: str | Path, camera: str | Path | None = None, split: str = "test") -> dict:
    """Run the model on every image; returns ``{"images", "failed": {path: error}, "poses", "results"}``."""
    model, dm = load_run_model(ckpt_path)
    items = find_images(input_path, camera, split)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows, failed, n_poses = [], {}, 0
    for it in items:
        try:
            rgb = _read_rgb(it.path)
        except ValueError as e:
            failed[str(it.path)] = str(e)
            log.error("%s", e)
            continue
        t0 = time.perf_counter()
        batch = {"rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))[None], "K": torch.as_tensor(it.K, dtype=torch.float32)[None]}
        est, rois = model.predict_instances(batch)
        dt = time.perf_counter() - t0
        poses = []
        for k in range(int(rois["obj_id"].numel())):
            if not bool(est.valid[k]):
                continue
            poses.append({"obj_id": int(rois["obj_id"][k]), "R": est.R[k].double().tolist(), "t": est.t[k].double().tolist(), "score": float(rois["score"][k])})
            rows.append(bop_io.BOPResult(it.scene_id, it.im_id, poses[-1]["obj_id"], poses[-1]["score"], np.asarray(poses[-1]["R"]), np.asarray(poses[-1]["t"]), dt))
        n_poses += len(poses)
        (out / f"{it.name}.json").write_text(json.dumps({"image": str(it.path), "scene_id": it.scene_id, "im_id": it.im_id, "K": it.K.tolist(), "poses": poses}, indent=2))
        cv2.imwrite(str(out / f"{it.name}_overlay.png"), _overlay(rgb, it.K, poses, dm.objects))
    bop_io.save_bop_results(out / "results.csv", rows)
    return {"images": len(items) - len(failed), "failed": failed, "poses": n_poses, "results": str(out / "results.csv")}
