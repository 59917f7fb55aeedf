"""One reader for every BOP dataset: LM-O, YCB-V and our synthetic set.

``BOPDataset`` yields one image per item: RGB, ``K``, depth when the split has it, every
annotated instance (obj id, pose, visible mask if present, boxes), up to ``num_neighbours``
other views of the same static scene with their relative camera motion, and per instance the
zoom-in crop with ``K_crop`` and the targets every stage needs in it (visible mask, depth,
2D keypoints, xyz coordinate map, surface-region labels). ``collate_bop`` stacks images and
concatenates instances (``inst_image`` says which image each belongs to).

Augmentation (training only) changes ``rgb``, what the networks see. The neighbour views are
not augmented, so a training item also carries ``rgb_unaugmented``, the image as stored: the
photometric loss compares the neighbours, warped, with it (as Monodepth2 feeds the network
the jittered frame and computes its loss on the original ones). Without augmentation the key
is absent and ``rgb`` is that image. The camera roll (``augment.roll_prob``) is the one
geometric augmentation: it moves the image, depth, masks, poses and neighbour views together
(``roll``), so ``rgb_unaugmented`` is the rolled view, and ``image_valid`` marks the pixels it
has from the stored view (its corners are 0).

The scene index and the neighbour views' pairing live in ``bop_scenes``, the augmentation in
``augment``; their names are re-exported here.
"""

from __future__ import annotations

import logging
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from lightning import LightningDataModule
from torch.utils.data import DataLoader, Dataset

from . import bop_io
from .augment import Augment
from .bop_scenes import LAYOUT, SceneData, closest_views, relative_motion, rotation_angle_deg, scan_split
from .checks import check_int, check_number
from .crops import crop_affine, crop_image, dynamic_zoom_in, xywh_to_center_side
from .registry import ObjectRegistry
from .resumable import EpochShuffleSampler, ResumableDataLoader
from .roll import mask_bbox, roll_matrices, roll_motion, roll_pose, rolled_bbox, warp_rolled

log = logging.getLogger(__name__)

__all__ = ["BOPDataModule", "BOPDataset", "Augment", "closest_views", "collate_bop", "relative_motion", "rotation_angle_deg", "scan_split"]


# ---------------------------------------------------------------------------- dataset
def _read_image(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise bop_io.BOPFormatError(f"{path}: missing or unreadable image")
    return img


class BOPDataset(Dataset):
    """Images of some splits of a BOP dataset (see the module docstring).

    Args:
        root: dataset root.
        splits: split folders to read (e.g. ``["train_pbr", "train_real"]`` or ``["test"]``).
        registry: the dataset's objects.
        train: training mode (dynamic zoom-in jitter, augmentation, shuffled neighbour choice).
        targets: optional ``[(scene_id, im_id), ...]`` (test targets / keyframes) restricting
            the images; instances of objects outside the registry are dropped.
        crop_size: side of the RGB zoom-in crop (pixels).
        out_size: side of the target maps (mask, depth, xyz, regions) in the crop.
        pad_scale: crop side = pad_scale x the box's longer side.
        scale_jitter, shift_jitter: dynamic zoom-in in training.
        num_neighbours: other views of the same scene per image (0 = none).
        neighbour_order: ``im_id`` (video datasets: consecutive frames are close) or ``pose``
            (views from random viewpoints, as pbr scenes and our synth: the ``num_neighbours``
            views whose camera is least rotated from this one's, by the relative motion).
        neighbour_window: with ``im_id``, neighbours are chosen among the ``neighbour_window``
            views closest in im_id on each side (at random in training).
        min_visib_fract: instances less visible than this are skipped (and counted).
        augment: an ``Augment`` for training, or ``None``.
        xyz_maps: compute the xyz / region targets ("depth" from GT depth, "render" with the
            renderer, "auto" = depth where the split has it, else render, "off").
        detections: ``bop_io.load_detections`` output; each item then carries its image's
            detections of known objects (``det_obj_id``, ``det_bbox`` xywh, ``det_score``).
        seed: base seed of the per-item random generators.
        image_stride: read every ``image_stride``-th annotated image of each scene, in im_id
            order (1 = all), before ``targets`` and the visibility filter.
    """

    def __init__(
        self,
        root: str | Path,
        splits: Sequence[str],
        registry: ObjectRegistry,
        train: bool = False,
        targets: Sequence[tuple[int, int]] | None = None,
        crop_size: int = 256,
        out_size: int = 64,
        pad_scale: float = 1.5,
        scale_jitter: float = 0.25,
        shift_jitter: float = 0.25,
        num_neighbours: int = 2,
        neighbour_order: str = "im_id",
        neighbour_window: int = 5,
        min_visib_fract: float = 0.0,
        augment: Augment | None = None,
        xyz_maps: str = "auto",
        detections: dict | None = None,
        seed: int = 0,
        scene_ids: Collection[int] | None = None,
        exclude_scene_ids: Collection[int] = (),
        image_stride: int = 1,
    ) -> None:
        self.root = Path(root)
        self.detections = detections
        check_int("image_stride", image_stride, 1)
        if not self.root.is_dir():
            raise FileNotFoundError(f"data.root={self.root} does not exist; expected a BOP dataset: {LAYOUT}")
        if xyz_maps not in ("auto", "depth", "render", "off"):
            raise ValueError(f"data.xyz_maps must be auto|depth|render|off, got {xyz_maps!r}")
        if neighbour_order not in ("im_id", "pose"):
            raise ValueError(f"data.neighbour_order must be im_id|pose, got {neighbour_order!r}")
        self.neighbour_order = neighbour_order
        self._closest: dict[tuple[str, int, int], list[tuple[int, np.ndarray]]] = {}
        self.registry, self.train = registry, train
        self.crop_size, self.out_size, self.pad_scale = int(crop_size), int(out_size), float(pad_scale)
        self.scale_jitter, self.shift_jitter = scale_jitter, shift_jitter
        self.num_neighbours, self.neighbour_window = int(num_neighbours), int(neighbour_window)
        self.min_visib_fract, self.augment, self.xyz_maps, self.seed = float(min_visib_fract), augment, xyz_maps, int(seed)
        keep = None if scene_ids is None else {int(i) for i in scene_ids}
        drop = {int(i) for i in exclude_scene_ids}
        self.scenes = [
            s for split in splits for s in scan_split(self.root, split) if (keep is None or s.scene_id in keep) and s.scene_id not in drop
        ]
        want = None if targets is None else {(int(a), int(b)) for a, b in targets}
        self.items: list[tuple[int, int]] = []  # (scene index, im_id)
        self.skipped_instances = 0
        self.unknown_objects: set[int] = set()
        for si, sc in enumerate(self.scenes):
            for im_id in sorted(sc.gt)[::image_stride]:
                if want is not None and (sc.scene_id, im_id) not in want:
                    continue
                if im_id not in sc.camera:
                    raise bop_io.BOPFormatError(f"{sc.path / 'scene_camera.json'}: no entry for image {im_id} of scene_gt.json")
                if im_id not in sc.rgb_ext:
                    raise bop_io.BOPFormatError(f"{sc.path / sc.rgb_dir}: image {im_id:06d} of scene_gt.json is missing")
                if self._instances(sc, im_id, count=True):
                    self.items.append((si, im_id))
        if not self.items:
            where = ", ".join(str(self.root / sp) for sp in splits)
            raise ValueError(
                f"{where}: no image with an annotated instance of the registry's objects {sorted(registry.objects)}"
                + ("" if targets is None else f" among the {len(want)} target images")
                + ("" if scene_ids is None else f" in scenes {sorted(keep)}")
            )
        if self.skipped_instances:
            log.info("%s %s: skipped %d instances with no visible pixels or visible below min_visib_fract %.2f", self.root.name, list(splits),
                     self.skipped_instances, self.min_visib_fract)
        if self.unknown_objects:
            log.info("%s: instances of objects %s outside the registry are ignored", self.root.name, sorted(self.unknown_objects))
        self._renderer = None

    def __len__(self) -> int:
        return len(self.items)

    # ------------------------------------------------------------------ helpers
    def _instances(self, sc: SceneData, im_id: int, count: bool = False) -> list[int]:
        """gt ids of the usable instances of an image (known object, visible)."""
        keep = []
        infos = sc.info.get(im_id) if sc.info is not None else None
        for gt_id, g in enumerate(sc.gt[im_id]):
            if g["obj_id"] not in self.registry.objects:
                if count:
                    self.unknown_objects.add(g["obj_id"])
                continue
            if infos is not None:
                inf = infos[gt_id]
                if inf["px_count_visib"] <= 0 or inf["visib_fract"] < self.min_visib_fract or inf["bbox_visib"][2] <= 0:
                    if count:
                        self.skipped_instances += 1
                    continue
            keep.append(gt_id)
        return keep

    def _image_path(self, sc: SceneData, im_id: int) -> Path:
        return sc.path / sc.rgb_dir / f"{im_id:06d}{sc.rgb_ext[im_id]}"

    def _load_rgb(self, sc: SceneData, im_id: int) -> np.ndarray:
        img = _read_image(self._image_path(sc, im_id))
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0

    def _load_depth(self, sc: SceneData, im_id: int) -> np.ndarray | None:
        if not sc.has_depth:
            return None
        path = sc.path / "depth" / f"{im_id:06d}.png"
        if not path.is_file():
            return None
        return bop_io.load_depth(path, sc.camera[im_id]["depth_scale"])

    def _load_mask(self, sc: SceneData, im_id: int, gt_id: int) -> np.ndarray | None:
        if not sc.has_masks:
            return None
        path = sc.path / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png"
        return _read_image(path, cv2.IMREAD_GRAYSCALE) > 127

    def _bbox(self, sc: SceneData, im_id: int, gt_id: int, K: np.ndarray, size: tuple[int, int]) -> np.ndarray | None:
        """``(x, y, w, h)``: ``bbox_visib`` if annotated, else the projected model points' box."""
        if sc.info is not None:
            return np.asarray(sc.info[im_id][gt_id]["bbox_visib"], dtype=np.float64)
        g = sc.gt[im_id][gt_id]
        pts = self.registry[g["obj_id"]].points.numpy().astype(np.float64) @ g["R"].T + g["t"]
        if (pts[:, 2] <= 0).any():
            return None
        uv = pts[:, :2] / pts[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        lo = np.maximum(uv.min(0), 0)
        hi = np.minimum(uv.max(0), [size[0] - 1, size[1] - 1])
        if (hi <= lo).any():
            return None
        return np.array([lo[0], lo[1], hi[0] - lo[0] + 1, hi[1] - lo[1] + 1])

    def _neighbours(self, sc: SceneData, im_id: int, rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
        if self.num_neighbours <= 0:
            return []
        if self.neighbour_order == "pose":  # fixed per view: computed once (a pbr scene has ~1000 views)
            key = (sc.split, sc.scene_id, im_id)
            if key not in self._closest:
                self._closest[key] = closest_views(sc, im_id, self.num_neighbours)
            return self._closest[key]
        others = sorted((abs(j - im_id), j) for j in sc.gt if j != im_id and j in sc.rgb_ext)
        cands = [j for _, j in others[: 2 * self.neighbour_window]]
        if self.train:
            rng.shuffle(cands)
        out = []
        for j in cands:
            T = relative_motion(sc, im_id, j)
            if T is not None:
                out.append((j, T))
            if len(out) == self.num_neighbours:
                break
        return out

    def _render_xyz(self, obj_id: int, R: np.ndarray, t: np.ndarray, K: np.ndarray, size: int) -> np.ndarray:
        from .render import Mesh, make_renderer

        if self._renderer is None:
            self._renderer = make_renderer("auto")
        mesh = self.registry.mesh(obj_id)
        out = self._renderer.render([Mesh(mesh.vertices, mesh.faces, np.zeros_like(mesh.vertices))], [(R, t)], K, (size, size))
        return np.where((out.inst == 0)[..., None], out.xyz, 0.0)

    # ------------------------------------------------------------------ item
    def __getitem__(self, idx: int) -> dict[str, Any]:
        si, im_id = self.items[idx]
        sc = self.scenes[si]
        # test: a fixed generator per image; training: fresh draws every epoch, reproducible
        # under seed_everything (the draw advances torch's generator of this process / worker)
        rng = np.random.default_rng([self.seed, si, im_id, int(torch.randint(0, 2**31 - 1, ()).item()) if self.train else 0])
        cam = sc.camera[im_id]
        K = cam["K"]
        rgb = self._load_rgb(sc, im_id)
        H, W = rgb.shape[:2]
        depth = self._load_depth(sc, im_id)
        gt_ids = self._instances(sc, im_id)
        masks = {g: self._load_mask(sc, im_id, g) for g in gt_ids}
        gts = {g: sc.gt[im_id][g] for g in gt_ids}
        extra = {}
        roll = self.augment.roll_angle(rng) if self.train and self.augment is not None else None
        boxes = valid = Rz = A = None
        if roll is not None:  # the camera rolled about its axis: every geometric quantity moves with it (datamodules.roll)
            Rz, A = roll_matrices(K, roll)
            rgb, depth, masks, gts, boxes, valid = self._roll_view(sc, im_id, rgb, depth, masks, gts, K, Rz, A)
        if self.train and self.augment is not None and self.augment.roll_prob > 0:  # the pixels the view saw (all, unrolled)
            extra["image_valid"] = torch.from_numpy(valid[None] if valid is not None else np.ones((1, H, W), bool))
        if self.train and self.augment is not None:
            fg = None
            if sc.has_masks:
                fg = np.zeros((H, W), bool)
                for m in masks.values():
                    fg |= m
            extra["rgb_unaugmented"] = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))  # the photometric loss's target
            rgb = self.augment(rgb, fg, rng)
        inst = []
        seg = np.zeros((H, W), np.int64)  # obj_id of the visible instance per pixel, 0 = background
        for gt_id in gt_ids:
            g = gts[gt_id]
            if masks[gt_id] is not None:  # its visible pixels are the object's, whether or not it is a training instance
                seg[masks[gt_id]] = g["obj_id"]
            bbox = boxes[gt_id] if boxes is not None else self._bbox(sc, im_id, gt_id, K, (W, H))
            if bbox is None:
                continue
            inst.append(self._instance(rgb, depth, masks[gt_id], K, g, gt_id, bbox, rng, sc.has_depth))
        nbrs = self._neighbours(sc, im_id, rng)
        nbr_rgb = [self._load_rgb(sc, j) for j, _ in nbrs]
        if Rz is not None:  # the neighbour cameras rolled alike: their images and the motion to them
            nbr_rgb = [warp_rolled(img, A) for img in nbr_rgb]
            nbrs = [(j, roll_motion(T, Rz)) for j, T in nbrs]
        det = {}
        if self.detections is not None:
            found = [d for d in self.detections.get((sc.scene_id, im_id), []) if d["obj_id"] in self.registry.objects]
            det = {"det_obj_id": torch.tensor([d["obj_id"] for d in found], dtype=torch.long),
                   "det_bbox": torch.as_tensor(np.array([d["bbox"] for d in found]).reshape(-1, 4), dtype=torch.float32),
                   "det_score": torch.tensor([d["score"] for d in found], dtype=torch.float32)}
        return det | extra | {
            "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))),
            "K": torch.as_tensor(K, dtype=torch.float32),
            "depth": torch.from_numpy(depth[None]) if depth is not None else torch.zeros(1, H, W),
            "has_depth": torch.tensor(depth is not None),
            "seg": torch.from_numpy(seg),
            "has_seg": torch.tensor(bool(sc.has_masks)),
            "scene_id": torch.tensor(sc.scene_id),
            "im_id": torch.tensor(im_id),
            "instances": inst,
            "neighbours_rgb": torch.stack([torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1))) for img in nbr_rgb])
            if nbrs
            else torch.zeros(0, 3, H, W),
            "neighbours_T": torch.as_tensor(np.stack([T for _, T in nbrs]) if nbrs else np.zeros((0, 4, 4)), dtype=torch.float32),
            "neighbours_im_id": torch.tensor([j for j, _ in nbrs], dtype=torch.long),
        }

    def _roll_view(self, sc: SceneData, im_id: int, rgb: np.ndarray, depth: np.ndarray | None, masks: dict, gts: dict, K: np.ndarray,
                   Rz: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, dict, dict, dict, np.ndarray]:
        """The view rolled by ``(Rz, A)`` (``roll_matrices``): its image, depth, visible masks, poses,
        boxes (``None`` for an instance the roll leaves below ``min_visib_fract``: its visible
        fraction scaled by the visible pixels kept) and the pixels the original view saw."""
        H, W = rgb.shape[:2]
        rgb = warp_rolled(rgb, A)
        depth = warp_rolled(depth, A, nearest=True) if depth is not None else None
        valid = warp_rolled(np.ones((H, W), np.uint8), A, nearest=True) > 0
        out_masks, out_gts, boxes = {}, {}, {}
        for gt_id, m in masks.items():
            g = gts[gt_id]
            R, t = roll_pose(g["R"], g["t"], Rz)
            out_gts[gt_id] = dict(g, R=R, t=t)
            if m is None:
                out_masks[gt_id] = None
                box = self._bbox(sc, im_id, gt_id, K, (W, H))
                boxes[gt_id] = rolled_bbox(box, A, (W, H)) if box is not None else None
                continue
            out_masks[gt_id] = warp_rolled(m.astype(np.uint8), A, nearest=True) > 0
            boxes[gt_id] = mask_bbox(out_masks[gt_id])
            if boxes[gt_id] is not None and sc.info is not None:
                inf = sc.info[im_id][gt_id]
                kept = out_masks[gt_id].sum() / max(float(inf["px_count_visib"]), 1.0)
                if inf["visib_fract"] * kept < self.min_visib_fract:
                    boxes[gt_id] = None
        return rgb, depth, out_masks, out_gts, boxes, valid

    def _instance(self, rgb, depth, mask, K, g, gt_id, bbox, rng, split_has_depth) -> dict[str, torch.Tensor]:
        obj = self.registry[g["obj_id"]]
        R, t = g["R"], g["t"]
        if self.train:
            center, side = dynamic_zoom_in(bbox, rng, self.pad_scale, self.scale_jitter, self.shift_jitter)
        else:
            center, side = xywh_to_center_side(bbox, self.pad_scale)
        A_in = crop_affine(center, side, self.crop_size)
        A_out = crop_affine(center, side, self.out_size)
        K_crop, K_out = A_in @ K, A_out @ K
        rgb_crop = crop_image(rgb, A_in, self.crop_size)
        out: dict[str, torch.Tensor] = {
            "obj_id": torch.tensor(g["obj_id"]),
            "gt_id": torch.tensor(gt_id),
            "R": torch.as_tensor(R, dtype=torch.float32),
            "t": torch.as_tensor(t, dtype=torch.float32),
            "bbox": torch.as_tensor(bbox, dtype=torch.float32),
            "roi_center": torch.as_tensor(center, dtype=torch.float32),
            "roi_scale": torch.tensor(float(side), dtype=torch.float32),
            "K_crop": torch.as_tensor(K_crop, dtype=torch.float32),
            "K_out": torch.as_tensor(K_out, dtype=torch.float32),
            "rgb_crop": torch.from_numpy(np.ascontiguousarray(rgb_crop.transpose(2, 0, 1))),
            "kp3d": obj.keypoints.float(),  # (G + 1, 3) metres: FPS keypoints + the centre
        }
        kp = obj.keypoints.numpy().astype(np.float64) @ R.T + t
        out["kp2d"] = torch.as_tensor((kp @ K_crop.T)[:, :2] / (kp @ K_crop.T)[:, 2:], dtype=torch.float32)  # crop pixels
        m_crop = crop_image(mask.astype(np.uint8), A_out, self.out_size, nearest=True) > 0 if mask is not None else None
        d_crop = crop_image(depth, A_out, self.out_size, nearest=True) if depth is not None else None
        out["mask_visib"] = torch.from_numpy(m_crop) if m_crop is not None else torch.zeros(self.out_size, self.out_size, dtype=torch.bool)
        out["has_mask"] = torch.tensor(m_crop is not None)
        out["depth_crop"] = torch.from_numpy(d_crop.astype(np.float32)) if d_crop is not None else torch.zeros(self.out_size, self.out_size)
        xyz = np.zeros((self.out_size, self.out_size, 3), np.float32)
        mode = self.xyz_maps
        if mode == "auto":
            mode = "depth" if (d_crop is not None and m_crop is not None) else "render"
        if mode == "depth" and d_crop is not None and m_crop is not None:
            vs, us = np.nonzero(m_crop & (d_crop > 0))
            z = d_crop[vs, us].astype(np.float64)
            rays = np.stack((us, vs, np.ones_like(us)), -1) @ np.linalg.inv(K_out).T
            Xc = rays * z[:, None]
            xyz[vs, us] = (Xc - t) @ R  # model frame: R^T (X - t)
        elif mode == "render":
            xyz = self._render_xyz(g["obj_id"], R, t, K_out, self.out_size).astype(np.float32)
            if m_crop is not None:
                xyz = xyz * m_crop[..., None]
        out["xyz"] = torch.from_numpy(np.ascontiguousarray(xyz.transpose(2, 0, 1)))
        valid = np.abs(xyz).sum(-1) > 0
        regions = np.full((self.out_size, self.out_size), -1, dtype=np.int64)
        if valid.any() and mode != "off":
            centres = self.registry.objects[g["obj_id"]].regions.numpy()
            d2 = ((xyz[valid][:, None] - centres[None]) ** 2).sum(-1)
            regions[valid] = d2.argmin(1)
        out["regions"] = torch.from_numpy(regions)
        return out


def collate_bop(samples: list[dict]) -> dict[str, Any]:
    """Stack images; concatenate instances with ``inst_image`` (their image's batch index).

    Neighbour views are padded to the batch's largest count with ``neighbours_valid``. Every
    value is a tensor (or a dict of tensors under ``inst``); what an extractor makes of them
    (e.g. ``extractor=simulated``'s hypotheses) is computed in the model."""
    sizes = {tuple(s["rgb"].shape) for s in samples}
    if len(sizes) != 1:
        raise ValueError(f"collate_bop: images of one batch must share a size, got {sorted(sizes)}")
    out: dict[str, Any] = {k: torch.stack([s[k] for s in samples]) for k in ("rgb", "K", "depth", "has_depth", "seg", "has_seg", "scene_id", "im_id")}
    if any("rgb_unaugmented" in s for s in samples):  # augmented training images: their stored image (the photometric target)
        out["rgb_unaugmented"] = torch.stack([s.get("rgb_unaugmented", s["rgb"]) for s in samples])
    if any("image_valid" in s for s in samples):  # rolled training views: the pixels their camera saw (the photometric loss's)
        out["image_valid"] = torch.stack([s.get("image_valid", torch.ones(1, *s["rgb"].shape[-2:], dtype=torch.bool)) for s in samples])
    insts = [(b, i) for b, s in enumerate(samples) for i in s["instances"]]
    keys = list(insts[0][1]) if insts else []
    out["inst"] = {k: torch.stack([i[k] for _, i in insts]) for k in keys}
    out["inst_image"] = torch.tensor([b for b, _ in insts], dtype=torch.long)
    S = max(s["neighbours_T"].shape[0] for s in samples)
    B, _, H, W = out["rgb"].shape
    nrgb = torch.zeros(B, S, 3, H, W)
    nT = torch.eye(4).repeat(B, S, 1, 1)
    nvalid = torch.zeros(B, S, dtype=torch.bool)
    for b, s in enumerate(samples):
        n = s["neighbours_T"].shape[0]
        nrgb[b, :n], nT[b, :n], nvalid[b, :n] = s["neighbours_rgb"], s["neighbours_T"], True
    out["neighbours_rgb"], out["neighbours_T"], out["neighbours_valid"] = nrgb, nT, nvalid
    if "det_obj_id" in samples[0]:  # external detections (data.detections), with their image's index
        for k in ("det_obj_id", "det_bbox", "det_score"):
            out[k] = torch.cat([s[k] for s in samples])
        out["det_image"] = torch.cat([torch.full((s["det_obj_id"].numel(),), b, dtype=torch.long) for b, s in enumerate(samples)])
    return out


# ------------------------------------------------------------------------ datamodule
def _load_keyframes(path: Path) -> list[tuple[int, int]]:
    """``SCENE/IMAGE`` lines (YCB-V's PoseCNN keyframe list, e.g. ``0048/000001``)."""
    if not path.is_file():
        raise FileNotFoundError(f"data.keyframes={path}: no such keyframe list (lines SCENE/IMAGE)")
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        try:
            a, b = line.split("/")
            out.append((int(a), int(b)))
        except ValueError as e:
            raise bop_io.BOPFormatError(f"{path}:{n}: expected SCENE/IMAGE, got {line!r}") from e
    return out


class BOPDataModule(LightningDataModule):
    """Lightning datamodule of a BOP dataset (``conf/data/{synth,lmo,ycbv}.yaml``).

    Args:
        dataset: a name for logs and tables (``lmo``, ``ycbv``, ``synth``, ...).
        root: dataset root; for ``synth`` ``null`` = generated on first use under ``cache_dir``.
        train_splits, val_split, test_split: split folders. ``val_split: holdout`` validates on
            the last ``val_holdout_scenes`` scenes of the first training split, which training
            then never sees (model selection never sees the test split).
        val_holdout_scenes: scenes held out by ``val_split: holdout``.
        val_image_stride: validate on every n-th image of each val scene (1 = all; synth's
            views come in pairs a few degrees apart, so 2 keeps one view of each pair).
        targets: test targets file relative to the root (BOP ``test_targets_bop19.json``) or
            ``null`` (every annotated image of the test split).
        keyframes: alternative: a keyframe list file (``SCENE/IMAGE`` lines).
        obj_ids, symmetric, names: the objects and the ADD-S set.
        num_keypoints, num_regions: FPS keypoints and surface regions of the registry.
        synth: generator parameters (``SynthParams`` fields) when ``root`` is null.
        cache_dir: where the synthetic dataset is cached.
        depth_range: ``[min, max]`` metres of plausible depth (for depth networks).
        augment: ``Augment`` fields, or ``null`` for none.
        detections: a BOP detections JSON (absolute, or relative to the root) for the test
            split, used by ``model.test_instances=file``; ``null`` = none.
        crop, loader and neighbour options: see ``BOPDataset``; ``xyz_maps: auto`` also skips
            the xyz / region targets when ``xyz_targets_wanted`` is false.

    Attributes:
        xyz_targets_wanted: whether the model reads the per-instance xyz / region maps (GDR-Net's
            targets). ``dgecn.run.build`` sets it from the model before ``setup``; true until
            then, so a datamodule used on its own makes every target as before.
    """

    xyz_targets_wanted: bool = True

    def __init__(
        self,
        dataset: str = "synth",
        root: str | None = None,
        train_splits: Sequence[str] = ("train_pbr",),
        val_split: str | None = "val",
        test_split: str = "test",
        val_holdout_scenes: int = 2,
        val_image_stride: int = 1,
        targets: str | None = "test_targets_bop19.json",
        keyframes: str | None = None,
        obj_ids: Sequence[int] | None = None,
        symmetric: Sequence[int] | None = None,
        names: dict | None = None,
        num_keypoints: int = 8,
        num_regions: int = 64,
        synth: dict | None = None,
        cache_dir: str = "data",
        depth_range: Sequence[float] = (0.1, 3.0),
        augment: dict | None = None,
        crop_size: int = 256,
        out_size: int = 64,
        pad_scale: float = 1.5,
        scale_jitter: float = 0.25,
        shift_jitter: float = 0.25,
        num_neighbours: int = 2,
        neighbour_order: str = "im_id",
        min_visib_fract: float = 0.1,
        xyz_maps: str = "auto",
        detections: str | None = None,
        batch_size: int = 8,
        num_workers: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__()
        for key, value, lo in (("batch_size", batch_size, 1), ("num_workers", num_workers, 0), ("crop_size", crop_size, 8), ("out_size", out_size, 8),
                               ("num_neighbours", num_neighbours, 0), ("num_keypoints", num_keypoints, 1), ("num_regions", num_regions, 1),
                               ("val_holdout_scenes", val_holdout_scenes, 0), ("val_image_stride", val_image_stride, 1)):
            check_int(f"data.{key}", value, lo)
        check_number("data.pad_scale", pad_scale, 0.0, lo_open=True)
        for key, value in (("scale_jitter", scale_jitter), ("shift_jitter", shift_jitter), ("min_visib_fract", min_visib_fract)):
            check_number(f"data.{key}", value, 0.0, 1.0)
        if len(depth_range) != 2 or not 0 < float(depth_range[0]) < float(depth_range[1]):
            raise ValueError(f"data.depth_range must be [min, max] metres with 0 < min < max, got {list(depth_range)}")
        if not train_splits:
            raise ValueError("data.train_splits must name at least one split folder (e.g. [train_pbr])")
        self.dataset = dataset
        if root is None:
            if dataset != "synth":
                raise ValueError(f"data.root is required for dataset {dataset!r} (the folder holding models_eval/ and the splits)")
            from .synth import SynthParams, ensure_dataset

            root = str(ensure_dataset(cache_dir, SynthParams(**(synth or {}))))
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"data.root={self.root} does not exist; expected a BOP dataset: {LAYOUT}")
        self.registry = ObjectRegistry(
            self.root, obj_ids, symmetric, {int(k): v for k, v in (names or {}).items()}, num_keypoints, num_regions
        )
        self.objects = self.registry.objects
        self.image_width = bop_io.dataset_image_width(self.root)
        self.train_splits, self.val_split, self.test_split = list(train_splits), val_split, test_split
        if val_split == test_split:
            log.warning("data.val_split=%s is the test split: model selection sees the test images", val_split)
        if val_split == "holdout" and int(val_holdout_scenes) < 1:
            raise ValueError(f"data.val_holdout_scenes must be >= 1 with data.val_split=holdout, got {val_holdout_scenes}")
        self.val_holdout_scenes, self.val_image_stride = int(val_holdout_scenes), int(val_image_stride)
        self.targets, self.keyframes = targets, keyframes
        self.depth_range = tuple(float(x) for x in depth_range)
        self.augment = Augment(**augment) if augment else None
        self.ds_kwargs = dict(
            crop_size=crop_size, out_size=out_size, pad_scale=pad_scale, scale_jitter=scale_jitter, shift_jitter=shift_jitter,
            num_neighbours=num_neighbours, neighbour_order=neighbour_order, xyz_maps=xyz_maps, seed=seed,
        )
        self.min_visib_fract = min_visib_fract
        self.detections = None
        if detections:
            path = Path(detections) if Path(detections).is_absolute() else self.root / detections
            if not path.is_file():
                raise FileNotFoundError(f"data.detections={detections}: {path} not found (a BOP detections JSON)")
            self.detections = bop_io.load_detections(path)
        self.batch_size, self.num_workers = int(batch_size), int(num_workers)
        self.test_conditions = [{"split": test_split}]

    def _test_images(self) -> list[tuple[int, int]] | None:
        if self.keyframes:
            return _load_keyframes(self.root / self.keyframes if not Path(self.keyframes).is_absolute() else Path(self.keyframes))
        if self.targets:
            path = self.root / self.targets
            if not path.is_file():
                raise FileNotFoundError(f"data.targets={self.targets}: {path} not found (set data.targets=null to test on every image)")
            return sorted({(t["scene_id"], t["im_id"]) for t in bop_io.load_test_targets(path)})
        return None

    def holdout_scene_ids(self) -> list[int]:
        """The last ``val_holdout_scenes`` scene ids of the first training split."""
        ids = sorted(sc.scene_id for sc in scan_split(self.root, self.train_splits[0]))
        if len(ids) <= self.val_holdout_scenes:
            raise ValueError(
                f"data.val_split=holdout: {self.root / self.train_splits[0]} has {len(ids)} scenes, "
                f"too few to hold out data.val_holdout_scenes={self.val_holdout_scenes} and still train"
            )
        return ids[-self.val_holdout_scenes :]

    def setup(self, stage: str | None = None) -> None:
        reg = self.registry
        if self.ds_kwargs["xyz_maps"] == "auto" and not self.xyz_targets_wanted:  # nothing reads them: ~40 % of an item's time on synth
            self.ds_kwargs = {**self.ds_kwargs, "xyz_maps": "off"}
        if stage in (None, "fit"):
            held = self.holdout_scene_ids() if self.val_split == "holdout" else []
            if held and len(self.train_splits) > 1:  # the held-out scenes belong to the first training split only
                self.train_set = torch.utils.data.ConcatDataset([
                    BOPDataset(self.root, self.train_splits[:1], reg, train=True, augment=self.augment, min_visib_fract=self.min_visib_fract,
                               exclude_scene_ids=held, **self.ds_kwargs),
                    BOPDataset(self.root, self.train_splits[1:], reg, train=True, augment=self.augment, min_visib_fract=self.min_visib_fract, **self.ds_kwargs),
                ])
            else:
                self.train_set = BOPDataset(self.root, self.train_splits, reg, train=True, augment=self.augment, min_visib_fract=self.min_visib_fract,
                                            exclude_scene_ids=held, **self.ds_kwargs)
            if self.val_split == "holdout":
                self.val_set = BOPDataset(self.root, self.train_splits[:1], reg, scene_ids=held, min_visib_fract=self.min_visib_fract,
                                          image_stride=self.val_image_stride, **self.ds_kwargs)
            elif self.val_split:
                self.val_set = BOPDataset(self.root, [self.val_split], reg, targets=self._test_images() if self.val_split == self.test_split else None,
                                          min_visib_fract=self.min_visib_fract if self.val_split != self.test_split else 0.0,
                                          image_stride=self.val_image_stride, **self.ds_kwargs)
        if stage in (None, "test", "validate"):
            self.test_set = BOPDataset(self.root, [self.test_split], reg, targets=self._test_images(), detections=self.detections, **self.ds_kwargs)

    def _loader(self, ds: Dataset, shuffle: bool) -> DataLoader:
        return DataLoader(ds, batch_size=self.batch_size, shuffle=shuffle, num_workers=self.num_workers, collate_fn=collate_bop, persistent_workers=self.num_workers > 0)

    def train_dataloader(self) -> DataLoader:
        """Shuffled per epoch from the run's seed; resumable mid-epoch (``datamodules/resumable.py``)."""
        return ResumableDataLoader(self.train_set, sampler=EpochShuffleSampler(len(self.train_set), torch.initial_seed()), batch_size=self.batch_size,
                                   num_workers=self.num_workers, collate_fn=collate_bop, persistent_workers=self.num_workers > 0)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, False)

    def test_dataloader(self) -> DataLoader:
        return self._loader(self.test_set, False)
