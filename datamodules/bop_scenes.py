"""The index of a BOP split and the pairing of a static scene's views.

``scan_split`` reads every scene folder of a split (its annotations, cameras and which image
files, depth maps and masks it has) into ``SceneData``; ``closest_views`` pairs a view with
the other views of the same static scene least rotated from it, with their relative camera
motion, the neighbour views of the photometric loss.

Relative motion of a neighbour view: ``X_nbr = T_rel[:3, :3] X + T_rel[:3, 3]`` for a point
``X`` in this view's camera frame (metres). It comes from ``cam_R_w2c/cam_t_w2c`` when both
views have them, else from the poses of the objects seen in both views (the scene is static);
a pair whose per-object estimates disagree (> ``rot_tol_deg`` degrees or ``trans_tol``
metres) is not used.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import bop_io

__all__ = ["LAYOUT", "SceneData", "closest_views", "relative_motion", "rotation_angle_deg", "scan_split"]

LAYOUT = (
    "<root>/models_eval/models_info.json and obj_XXXXXX.ply, "
    "<root>/<split>/<scene 6 digits>/{rgb|gray}/, scene_gt.json, scene_camera.json "
    "[, scene_gt_info.json, depth/, mask_visib/]"
)


@dataclass
class SceneData:
    """One scene folder of a split: its annotations per image id (``gt``: ``scene_gt.json``
    with ``R``, ``t`` in metres; ``info``: ``scene_gt_info.json`` when present), cameras
    (``scene_camera.json``), the image folder's name and each image's file extension, and
    whether it has depth maps and visible masks."""

    split: str
    scene_id: int
    path: Path
    gt: dict[int, list[dict]]
    info: dict[int, list[dict]] | None
    camera: dict[int, dict]
    rgb_dir: str
    rgb_ext: dict[int, str] = field(default_factory=dict)
    has_depth: bool = False
    has_masks: bool = False


def scan_split(root: Path, split: str) -> list[SceneData]:
    """Every scene of ``root/split``; raises with the expected layout when it is missing."""
    d = root / split
    if not d.is_dir():
        have = sorted(p.name for p in root.iterdir() if p.is_dir()) if root.is_dir() else []
        raise FileNotFoundError(f"split {split!r} not found: no folder {d} (the root has {have}); expected {LAYOUT}")
    scenes = []
    for sd in sorted(p for p in d.iterdir() if p.is_dir() and p.name.isdigit()):
        gt_path, cam_path = sd / "scene_gt.json", sd / "scene_camera.json"
        for p in (gt_path, cam_path):
            if not p.is_file():
                raise FileNotFoundError(f"{p} is missing; expected {LAYOUT}")
        info_path = sd / "scene_gt_info.json"
        rgb_dir = "rgb" if (sd / "rgb").is_dir() else "gray" if (sd / "gray").is_dir() else None
        if rgb_dir is None:
            raise FileNotFoundError(f"{sd} has no rgb/ (or gray/) folder; expected {LAYOUT}")
        exts = {}
        for f in (sd / rgb_dir).iterdir():
            if f.stem.isdigit() and f.suffix.lower() in (".png", ".jpg", ".jpeg", ".tif"):
                exts[int(f.stem)] = f.suffix
        scenes.append(
            SceneData(
                split=split,
                scene_id=int(sd.name),
                path=sd,
                gt=bop_io.load_scene_gt(gt_path),
                info=bop_io.load_scene_gt_info(info_path) if info_path.is_file() else None,
                camera=bop_io.load_scene_camera(cam_path),
                rgb_dir=rgb_dir,
                rgb_ext=exts,
                has_depth=(sd / "depth").is_dir(),
                has_masks=(sd / "mask_visib").is_dir(),
            )
        )
    if not scenes:
        raise FileNotFoundError(f"{d} holds no scene folders (000000, 000001, ...); expected {LAYOUT}")
    return scenes


def _pose4(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def relative_motion(
    scene: SceneData, src: int, dst: int, rot_tol_deg: float = 2.0, trans_tol: float = 0.01
) -> np.ndarray | None:
    """``(4, 4)`` camera motion from view ``src`` to view ``dst`` of a static scene, or ``None``.

    From the world-to-camera poses when both views have them; else from every object seen in
    both (``T_dst_m2c T_src_m2c^-1``), which must agree within the tolerances.
    """
    cs, cd = scene.camera[src], scene.camera[dst]
    if "R_w2c" in cs and "R_w2c" in cd:
        return _pose4(cd["R_w2c"], cd["t_w2c"]) @ np.linalg.inv(_pose4(cs["R_w2c"], cs["t_w2c"]))
    by_obj_s = {}
    for g in scene.gt.get(src, []):
        by_obj_s.setdefault(g["obj_id"], []).append(g)
    ests = []
    for g in scene.gt.get(dst, []):
        same = by_obj_s.get(g["obj_id"], [])
        if len(same) == 1:  # ambiguous with several instances of one object
            ests.append(_pose4(g["R"], g["t"]) @ np.linalg.inv(_pose4(same[0]["R"], same[0]["t"])))
    if not ests:
        return None
    ref = ests[0]
    for T in ests[1:]:
        if rotation_angle_deg(T[:3, :3] @ ref[:3, :3].T) > rot_tol_deg or np.linalg.norm(T[:3, 3] - ref[:3, 3]) > trans_tol:
            return None
    return ref


def rotation_angle_deg(T: np.ndarray) -> float:
    """The rotation angle (degrees) of a ``(4, 4)`` or ``(3, 3)`` motion."""
    c = (np.trace(np.asarray(T)[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def closest_views(sc: SceneData, im_id: int, n: int) -> list[tuple[int, np.ndarray]]:
    """The ``n`` other views of the scene whose camera is least rotated from ``im_id``'s (ties:
    the shorter baseline), with their relative motion; views without one are skipped. The
    cameras of a static scene look at it, so their rotation is the viewpoint change, and the
    photometric loss needs the smallest one."""
    found = []
    for j in sc.gt:
        if j == im_id or j not in sc.rgb_ext:
            continue
        T = relative_motion(sc, im_id, j)
        if T is not None:
            found.append((rotation_angle_deg(T), float(np.linalg.norm(T[:3, 3])), j, T))
    found.sort(key=lambda f: f[:3])
    return [(j, T) for _, _, j, T in found[:n]]
