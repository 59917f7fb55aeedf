"""Read and write the BOP format (``bop_toolkit/docs/bop_datasets_format.md``).

Files are in millimetres; everything returned here is in metres (and everything written is
converted back). This module is the only place in the code base where that conversion happens.
A malformed file raises ``BOPFormatError`` naming the file and the offending key.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BOPFormatError",
    "load_detections",
    "BOPResult",
    "load_json",
    "save_json",
    "load_scene_gt",
    "save_scene_gt",
    "load_scene_gt_info",
    "save_scene_gt_info",
    "load_scene_camera",
    "save_scene_camera",
    "load_models_info",
    "save_models_info",
    "load_model",
    "save_model",
    "load_depth",
    "load_test_targets",
    "save_test_targets",
    "load_bop_results",
    "save_bop_results",
]

MM_PER_M = 1000.0


class BOPFormatError(ValueError):
    """A BOP file is missing, not JSON, lacks a key or has a value of the wrong shape."""


def _err(path: Path | str, msg: str) -> BOPFormatError:
    return BOPFormatError(f"{path}: {msg}")


def load_json(path: str | Path, keys_to_int: bool = True) -> Any:
    """Load a JSON file; with ``keys_to_int`` the keys of every dict that are integer strings
    (BOP scene/image/object ids) become ints."""
    path = Path(path)
    if not path.is_file():
        raise _err(path, "file not found")
    try:
        with open(path) as f:
            data = json.load(f)
    except json.JSONDecodeError as e:
        raise _err(path, f"not valid JSON ({e})") from e
    if keys_to_int:
        data = _int_keys(data)
    return data


def _int_keys(x: Any) -> Any:
    if isinstance(x, dict):
        return {(int(k) if isinstance(k, str) and k.lstrip("-").isdigit() else k): _int_keys(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_int_keys(v) for v in x]
    return x


def _to_builtin(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _to_builtin(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_builtin(v) for v in x]
    if isinstance(x, np.ndarray):
        return _to_builtin(x.tolist())
    if isinstance(x, (np.floating,)):
        return float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


def save_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as JSON (numpy arrays and scalars converted, keys as strings)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        json.dump(_to_builtin(data), f, indent=2)


def _get(d: dict, key: str, path: Path, where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise _err(path, f"missing key '{key}' in {where}")
    return d[key]


def _array(value: Any, shape: tuple[int, ...], path: Path, where: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise _err(path, f"{where} is not numeric") from e
    if a.size != int(np.prod(shape)):
        raise _err(path, f"{where} must have {int(np.prod(shape))} values (shape {shape}), got {a.size}")
    return a.reshape(shape)


def _dict_of(data: Any, path: Path, what: str) -> dict:
    if not isinstance(data, dict):
        raise _err(path, f"expected a JSON object mapping {what} ids to entries, got {type(data).__name__}")
    return data


# ----------------------------------------------------------------------------- scene_gt
def load_scene_gt(path: str | Path) -> dict[int, list[dict]]:
    """``scene_gt.json`` -> ``{im_id: [{"obj_id": int, "R": (3,3), "t": (3,) metres}, ...]}``
    (list order = BOP ``gt_id``)."""
    path = Path(path)
    data = _dict_of(load_json(path), path, "image")
    out: dict[int, list[dict]] = {}
    for im_id, insts in data.items():
        rows = []
        for gt_id, g in enumerate(insts):
            w = f"image {im_id}, gt {gt_id}"
            rows.append(
                {
                    "obj_id": int(_get(g, "obj_id", path, w)),
                    "R": _array(_get(g, "cam_R_m2c", path, w), (3, 3), path, f"{w} cam_R_m2c"),
                    "t": _array(_get(g, "cam_t_m2c", path, w), (3,), path, f"{w} cam_t_m2c") / MM_PER_M,
                }
            )
        out[int(im_id)] = rows
    return out


def save_scene_gt(path: str | Path, scene_gt: dict[int, list[dict]]) -> None:
    """Inverse of ``load_scene_gt`` (t written in millimetres)."""
    save_json(
        path,
        {
            im_id: [
                {
                    "cam_R_m2c": np.asarray(g["R"], dtype=np.float64).reshape(9).tolist(),
                    "cam_t_m2c": (np.asarray(g["t"], dtype=np.float64).reshape(3) * MM_PER_M).tolist(),
                    "obj_id": int(g["obj_id"]),
                }
                for g in insts
            ]
            for im_id, insts in scene_gt.items()
        },
    )


# ------------------------------------------------------------------------ scene_gt_info
_GT_INFO_KEYS = ("bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract")


def load_scene_gt_info(path: str | Path) -> dict[int, list[dict]]:
    """``scene_gt_info.json`` -> ``{im_id: [{"bbox_obj": (4,) xywh px, "bbox_visib", "px_count_all",
    "px_count_valid", "px_count_visib", "visib_fract"}]}`` (pixels, unitless)."""
    path = Path(path)
    data = _dict_of(load_json(path), path, "image")
    out = {}
    for im_id, insts in data.items():
        rows = []
        for gt_id, g in enumerate(insts):
            w = f"image {im_id}, gt {gt_id}"
            row = {k: _get(g, k, path, w) for k in _GT_INFO_KEYS}
            row["bbox_obj"] = _array(row["bbox_obj"], (4,), path, f"{w} bbox_obj").astype(np.int64)
            row["bbox_visib"] = _array(row["bbox_visib"], (4,), path, f"{w} bbox_visib").astype(np.int64)
            for k in ("px_count_all", "px_count_valid", "px_count_visib"):
                row[k] = int(row[k])
            row["visib_fract"] = float(row["visib_fract"])
            rows.append(row)
        out[int(im_id)] = rows
    return out


def save_scene_gt_info(path: str | Path, scene_gt_info: dict[int, list[dict]]) -> None:
    """Inverse of ``load_scene_gt_info``."""
    save_json(path, {im: [{k: g[k] for k in _GT_INFO_KEYS} for g in insts] for im, insts in scene_gt_info.items()})


# ------------------------------------------------------------------------- scene_camera
def dataset_image_width(root: str | Path, default: float = 640.0) -> float:
    """The image width in pixels from ``root/camera.json`` (BOP's dataset camera), else
    ``default`` (640, LM-O's and YCB-V's). Scales the MSPD thresholds."""
    path = Path(root) / "camera.json"
    if not path.is_file():
        return float(default)
    cam = load_json(path, keys_to_int=False)
    if not isinstance(cam, dict) or not isinstance(cam.get("width", default), (int, float)) or cam.get("width", default) <= 0:
        raise _err(path, f"'width' must be a positive number of pixels, got {cam.get('width') if isinstance(cam, dict) else cam!r}")
    return float(cam.get("width", default))


def load_scene_camera(path: str | Path) -> dict[int, dict]:
    """``scene_camera.json`` -> ``{im_id: {"K": (3,3), "depth_scale": float, optional "R_w2c": (3,3),
    "t_w2c": (3,) metres}}``. ``depth_scale`` stays as in BOP: millimetres per stored unit."""
    path = Path(path)
    data = _dict_of(load_json(path), path, "image")
    out = {}
    for im_id, c in data.items():
        w = f"image {im_id}"
        cam = {
            "K": _array(_get(c, "cam_K", path, w), (3, 3), path, f"{w} cam_K"),
            "depth_scale": float(c.get("depth_scale", 1.0)),
        }
        if "cam_R_w2c" in c or "cam_t_w2c" in c:
            cam["R_w2c"] = _array(_get(c, "cam_R_w2c", path, w), (3, 3), path, f"{w} cam_R_w2c")
            cam["t_w2c"] = _array(_get(c, "cam_t_w2c", path, w), (3,), path, f"{w} cam_t_w2c") / MM_PER_M
        for k in ("elev", "mode"):
            if k in c:
                cam[k] = c[k]
        out[int(im_id)] = cam
    return out


def save_scene_camera(path: str | Path, scene_camera: dict[int, dict]) -> None:
    """Inverse of ``load_scene_camera``."""
    data = {}
    for im_id, cam in scene_camera.items():
        c = {"cam_K": np.asarray(cam["K"], dtype=np.float64).reshape(9).tolist(), "depth_scale": float(cam.get("depth_scale", 1.0))}
        if "R_w2c" in cam:
            c["cam_R_w2c"] = np.asarray(cam["R_w2c"], dtype=np.float64).reshape(9).tolist()
            c["cam_t_w2c"] = (np.asarray(cam["t_w2c"], dtype=np.float64).reshape(3) * MM_PER_M).tolist()
        for k in ("elev", "mode"):
            if k in cam:
                c[k] = cam[k]
        data[im_id] = c
    save_json(path, data)


# -------------------------------------------------------------------------- models_info
def load_models_info(path: str | Path) -> dict[int, dict]:
    """``models_info.json`` -> ``{obj_id: {"diameter": m, "min": (3,) m, "extents": (3,) m,
    "symmetries_discrete": (S,4,4) translation in m, "symmetries_continuous": [{"axis": (3,),
    "offset": (3,) m}]}}``."""
    path = Path(path)
    data = _dict_of(load_json(path), path, "object")
    out = {}
    for obj_id, m in data.items():
        w = f"object {obj_id}"
        info: dict[str, Any] = {"diameter": float(_get(m, "diameter", path, w)) / MM_PER_M}
        if not info["diameter"] > 0:
            raise _err(path, f"{w} diameter must be > 0, got {m['diameter']}")
        if all(k in m for k in ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")):
            info["min"] = np.array([m["min_x"], m["min_y"], m["min_z"]], dtype=np.float64) / MM_PER_M
            info["extents"] = np.array([m["size_x"], m["size_y"], m["size_z"]], dtype=np.float64) / MM_PER_M
        disc = []
        for i, s in enumerate(m.get("symmetries_discrete", [])):
            T = _array(s, (4, 4), path, f"{w} symmetries_discrete[{i}]").copy()
            T[:3, 3] /= MM_PER_M
            disc.append(T)
        info["symmetries_discrete"] = np.stack(disc) if disc else np.zeros((0, 4, 4))
        cont = []
        for i, s in enumerate(m.get("symmetries_continuous", [])):
            ww = f"{w} symmetries_continuous[{i}]"
            cont.append(
                {
                    "axis": _array(_get(s, "axis", path, ww), (3,), path, f"{ww} axis"),
                    "offset": _array(s.get("offset", [0, 0, 0]), (3,), path, f"{ww} offset") / MM_PER_M,
                }
            )
        info["symmetries_continuous"] = cont
        out[int(obj_id)] = info
    return out


def save_models_info(path: str | Path, models_info: dict[int, dict]) -> None:
    """Inverse of ``load_models_info`` (millimetres in the file)."""
    data = {}
    for obj_id, info in models_info.items():
        m: dict[str, Any] = {"diameter": float(info["diameter"]) * MM_PER_M}
        if "min" in info:
            for a, lo, size in zip("xyz", info["min"], info["extents"]):
                m[f"min_{a}"] = float(lo) * MM_PER_M
                m[f"size_{a}"] = float(size) * MM_PER_M
        disc = []
        for T in info.get("symmetries_discrete", []):
            T = np.asarray(T, dtype=np.float64).copy()
            T[:3, 3] *= MM_PER_M
            disc.append(T.reshape(16).tolist())
        if disc:
            m["symmetries_discrete"] = disc
        cont = [
            {"axis": np.asarray(s["axis"], dtype=np.float64).tolist(), "offset": (np.asarray(s["offset"], dtype=np.float64) * MM_PER_M).tolist()}
            for s in info.get("symmetries_continuous", [])
        ]
        if cont:
            m["symmetries_continuous"] = cont
        data[obj_id] = m
    save_json(path, data)


# ------------------------------------------------------------------------------- models
def load_model(path: str | Path):
    """A BOP ``.ply`` model (millimetres) as a ``trimesh.Trimesh`` in metres."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise _err(path, "model file not found")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many types on bad files
        raise _err(path, f"cannot read PLY model ({e})") from e
    if len(mesh.vertices) == 0:
        raise _err(path, "model has no vertices")
    mesh.apply_scale(1.0 / MM_PER_M)
    return mesh


def save_model(path: str | Path, mesh) -> None:
    """Write a metre-unit ``trimesh.Trimesh`` as a BOP ``.ply`` in millimetres."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    m = mesh.copy()
    m.apply_scale(MM_PER_M)
    m.export(path, file_type="ply", encoding="binary")


def load_depth(path: str | Path, depth_scale: float) -> np.ndarray:
    """A BOP depth PNG (uint16, ``value * depth_scale`` = millimetres) as ``(H, W)`` float32 metres."""
    import cv2

    path = Path(path)
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise _err(path, "cannot read depth image")
    if d.ndim != 2:
        raise _err(path, f"depth image must be single-channel, got shape {d.shape}")
    return (d.astype(np.float32) * float(depth_scale) / MM_PER_M).astype(np.float32)


# ------------------------------------------------------------------------- test targets
def load_test_targets(path: str | Path) -> list[dict]:
    """``test_targets_bop19.json`` -> ``[{"scene_id", "im_id", "obj_id", "inst_count"}]`` (ints)."""
    path = Path(path)
    data = load_json(path, keys_to_int=False)
    if not isinstance(data, list):
        raise _err(path, f"expected a JSON list of targets, got {type(data).__name__}")
    out = []
    for i, t in enumerate(data):
        out.append({k: int(_get(t, k, path, f"target {i}")) for k in ("scene_id", "im_id", "obj_id", "inst_count")})
    return out


def load_detections(path: str | Path) -> dict[tuple[int, int], list[dict]]:
    """A BOP detections JSON (the BOP challenge's default detections: a list of
    ``{"scene_id", "image_id", "category_id", "score", "bbox": [x, y, w, h]}``, pixels) ->
    ``{(scene_id, im_id): [{"obj_id", "score", "bbox" (4,)}, ...]}``."""
    path = Path(path)
    data = load_json(path, keys_to_int=False)
    if not isinstance(data, list):
        raise _err(path, f"expected a JSON list of detections, got {type(data).__name__}")
    out: dict[tuple[int, int], list[dict]] = {}
    for i, d in enumerate(data):
        where = f"detection {i}"
        bbox = _array(_get(d, "bbox", path, where), (4,), path, where + " bbox")
        if not (np.isfinite(bbox).all() and bbox[2] > 0 and bbox[3] > 0):
            raise _err(path, f"{where}: bbox must be finite [x, y, w, h] with w, h > 0, got {bbox.tolist()}")
        key = (int(_get(d, "scene_id", path, where)), int(_get(d, "image_id", path, where)))
        out.setdefault(key, []).append({"obj_id": int(_get(d, "category_id", path, where)), "score": float(_get(d, "score", path, where)),
                                        "bbox": bbox})
    return out


def save_test_targets(path: str | Path, targets: list[dict]) -> None:
    """Inverse of ``load_test_targets``."""
    save_json(path, [{k: int(t[k]) for k in ("im_id", "inst_count", "obj_id", "scene_id")} for t in targets])


# ------------------------------------------------------------------------------ results
@dataclass
class BOPResult:
    """One pose estimate of a BOP results file. ``R (3,3)``, ``t (3,)`` metres, ``time`` seconds
    per image (``-1`` = unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


_RESULT_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


def save_bop_results(path: str | Path, rows: list[BOPResult]) -> None:
    """Write a results CSV exactly as the BOP toolkit reads it: header
    ``scene_id,im_id,obj_id,score,R,t,time``, R as 9 row-major values and t as 3 values in
    millimetres, each separated by spaces."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(_RESULT_HEADER)]
    for r in rows:
        R = " ".join(repr(float(v)) for v in np.asarray(r.R, dtype=np.float64).reshape(9))
        t = " ".join(repr(float(v)) for v in np.asarray(r.t, dtype=np.float64).reshape(3) * MM_PER_M)
        lines.append(f"{int(r.scene_id)},{int(r.im_id)},{int(r.obj_id)},{float(r.score)!r},{R},{t},{float(r.time)!r}")
    path.write_text("\n".join(lines) + "\n")


def load_bop_results(path: str | Path) -> list[BOPResult]:
    """Read a BOP results CSV (ours or another method's); t converted to metres."""
    path = Path(path)
    if not path.is_file():
        raise _err(path, "results file not found")
    rows = []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or [h.strip() for h in header] != _RESULT_HEADER:
            raise _err(path, f"header must be {','.join(_RESULT_HEADER)}, got {','.join(header or [])}")
        for line_no, rec in enumerate(reader, start=2):
            if not rec:
                continue
            if len(rec) != 7:
                raise _err(path, f"line {line_no}: expected 7 comma-separated fields, got {len(rec)}")
            try:
                R = np.array([float(v) for v in rec[4].split()], dtype=np.float64)
                t = np.array([float(v) for v in rec[5].split()], dtype=np.float64)
                row = BOPResult(int(rec[0]), int(rec[1]), int(rec[2]), float(rec[3]), R, t, float(rec[6]))
            except ValueError as e:
                raise _err(path, f"line {line_no}: non-numeric field ({e})") from e
            if R.size != 9 or t.size != 3:
                raise _err(path, f"line {line_no}: R needs 9 values and t 3, got {R.size} and {t.size}")
            row.R = R.reshape(3, 3)
            row.t = t / MM_PER_M
            if not (np.isfinite(row.R).all() and np.isfinite(row.t).all() and math.isfinite(row.score)):
                raise _err(path, f"line {line_no}: non-finite values")
            rows.append(row)
    return rows
