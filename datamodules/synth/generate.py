"""Render the built-in synthetic dataset into the BOP layout.

Each scene is a static arrangement of the objects standing on a textured ground plane (random
yaw, a random resting side, no interpenetration; they occlude each other from low views), lit
by one directional light with random direction, intensity and tint (Lambertian, so every view
of a scene sees the same colours: what a photometric loss between neighbour views needs),
seen by ``views`` cameras looking at the scene from random azimuths, elevations and
distances. With ``clip_views`` > 1 the views come in short camera paths: each path starts at a
random viewpoint and its next views move a few degrees along the orbit (azimuth steps of
4-8 degrees, elevation +-2 degrees, distance x0.97-1.03), as consecutive video frames do. A
view then has neighbours close enough for the photometric loss (between random viewpoints
20-180 degrees apart, a depth 10 % off warps as badly as a constant one: the loss has no basin
to descend). Per view: ``rgb/`` (PNG), ``depth/`` (uint16, ``depth_scale`` = 0.1 mm per unit),
``mask/`` and ``mask_visib/`` (``IMID_GTID.png``), and the entries of ``scene_gt.json``,
``scene_gt_info.json`` and ``scene_camera.json`` (with ``cam_R_w2c``/``cam_t_w2c``).
Splits: ``train_pbr`` and ``test`` (+ ``test_targets_bop19.json``).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

from .. import bop_io
from ..render import Mesh, Renderer, full_masks, make_renderer
from .objects import SynthObject, make_objects, models_info_entry

log = logging.getLogger(__name__)

__all__ = ["SynthParams", "GT_INFO_MODES", "SPLIT_CODES", "silhouettes", "scene_seed", "generate", "dataset_dir", "ensure_dataset", "look_at", "DEPTH_SCALE"]

DEPTH_SCALE = 0.1  # mm per stored depth unit (max 6.5 m)
#: ``SynthParams.gt_info``: ``"full"`` counts an object's whole silhouette, the part outside the
#: image included, as BOP's ``calc_gt_info.py`` does (rendered on a canvas 3x the image's, the
#: image in its middle), so ``visib_fract`` falls with truncation and ``bbox_obj`` may leave the
#: image; ``"in_image"`` counts the pixels inside the image only (the generator before
#: 2026-12-25): an object with one pixel in the frame was "fully visible", passed
#: ``min_visib_fract``, and its RoI of a pixel or two put its keypoints hundreds of RoI widths away.
GT_INFO_MODES = ("full", "in_image")
COMPLETE = ".complete"


@dataclass(frozen=True)
class SynthParams:
    """Everything that determines the generated dataset (and so its cache key). The defaults are
    ``conf/data/synth.yaml``'s ``synth`` block (what ``python train.py`` renders), which a test
    keeps equal, so ``dgecn-synth`` without options writes the same dataset."""

    scenes: int = 96  # train_pbr scenes
    test_scenes: int = 3
    val_scenes: int = 10  # the "val" split: model selection never sees the test scenes
    views: int = 8  # camera views per scene
    clip_views: int = 2  # consecutive views per short camera path (1 = every view from a random viewpoint)
    width: int = 320
    height: int = 240
    focal: float = 360.0  # px
    num_objects: int = 5
    seed: int = 0
    min_visib_fract: float = 0.1  # test targets: instances at least this visible
    version: int = 2  # the generator's scene seeding (scene_seed): 2 per split, 1 (the old) numbers the scenes across the splits
    gt_info: str = "full"  # scene_gt_info's px_count_all / bbox_obj / visib_fract: "full" silhouette (BOP's), "in_image" (before 2026-12-25)

    def __post_init__(self) -> None:
        for k in ("scenes", "views", "clip_views", "width", "height"):
            if getattr(self, k) < 1:
                raise ValueError(f"synth {k} must be >= 1, got {getattr(self, k)}")
        for k in ("test_scenes", "val_scenes"):
            if getattr(self, k) < 0:
                raise ValueError(f"synth {k} must be >= 0, got {getattr(self, k)}")
        if self.version not in (1, 2):
            raise ValueError(f"synth version must be 1 or 2 (the generator's scene seeding), got {self.version}")
        if self.gt_info not in GT_INFO_MODES:
            raise ValueError(f"synth gt_info must be one of {GT_INFO_MODES} (how scene_gt_info counts a truncated object), got {self.gt_info!r}")

    def key(self) -> str:
        return hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:10]

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.focal, 0.0, (self.width - 1) / 2.0], [0.0, self.focal, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``R (3, 3)``, ``t (3,)`` of an OpenCV camera (x right, y down, z forward) at
    ``eye`` looking at ``target`` (metres)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-8:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack((x, y, z))
    return R, -R @ eye


def _ground(rng: np.random.Generator, size: float = 1.2, n: int = 96) -> trimesh.Trimesh:
    """A textured square at z = 0: checker + stripes + noise in random colours."""
    lin = np.linspace(-size / 2, size / 2, n + 1)
    xx, yy = np.meshgrid(lin, lin)
    v = np.stack((xx.ravel(), yy.ravel(), np.zeros(xx.size)), -1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    f = np.concatenate((np.stack((a, b, c), -1), np.stack((a, c, d), -1)))
    c1, c2 = rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3)
    period = rng.uniform(0.04, 0.12)
    checker = ((np.floor(v[:, 0] / period) + np.floor(v[:, 1] / period)) % 2)[:, None]
    stripes = 0.5 + 0.5 * np.sin(v @ rng.normal(0, 60, 3))[:, None]
    col = checker * c1 + (1 - checker) * c2
    col = np.clip(col * (0.7 + 0.3 * stripes) + rng.normal(0, 0.05, col.shape), 0, 1)
    m = trimesh.Trimesh(v, f, process=False)
    m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.concatenate((np.rint(col * 255), np.full((len(v), 1), 255)), 1).astype(np.uint8))
    return m


def _albedo(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.asarray(mesh.visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0


def _shade(albedo: np.ndarray, normals_world: np.ndarray, light: dict) -> np.ndarray:
    lam = np.clip(normals_world @ light["direction"], 0.0, None)
    return np.clip(albedo * light["tint"] * (light["ambient"] + light["diffuse"] * lam[:, None]), 0.0, 1.0)


def _place(objects: list[SynthObject], rng: np.random.Generator) -> list[np.ndarray]:
    """Model-to-world ``(4, 4)`` poses: random resting side and yaw, on the ground, apart."""
    poses, placed = [], []
    for obj in objects:
        rest = [np.eye(3), trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3], trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]]
        R_rest = rest[rng.integers(len(rest))]
        yaw = rng.uniform(0, 2 * np.pi)
        R_yaw = trimesh.transformations.rotation_matrix(yaw, [0, 0, 1])[:3, :3]
        R = R_yaw @ R_rest
        v = obj.mesh.vertices @ R.T
        radius = float(np.linalg.norm(v[:, :2], axis=1).max())
        for _ in range(200):
            xy = rng.uniform(-0.11, 0.11, 2)
            if all(np.linalg.norm(xy - p) > radius + r + 0.005 for p, r in placed):
                break
        else:  # crowded: put it further out
            xy = rng.normal(0, 1, 2)
            xy = xy / np.linalg.norm(xy) * (0.2 + radius + max(r for _, r in placed))
        placed.append((xy, radius))
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = [xy[0], xy[1], -v[:, 2].min()]
        poses.append(T)
    return poses


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)]


def silhouettes(renderer: Renderer, meshes: list[Mesh], poses: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, size: tuple[int, int], mode: str) -> tuple[np.ndarray, list[int], list[list[int]]]:
    """Each instance's unoccluded silhouette and the two figures ``scene_gt_info`` takes from it.

    Args:
        meshes, poses: the instances (model-to-camera ``R (3, 3)``, ``t (3,)`` metres); K: ``(3, 3)``;
        size: ``(W, H)`` pixels; mode: ``GT_INFO_MODES``.

    Returns:
        ``full (n, H, W)`` bool (the ``mask/`` images: the silhouette inside the image),
        ``px_count_all`` (n,) and ``bbox_obj`` (n,) ``[x, y, w, h]`` pixels of the silhouette,
        with ``mode="full"`` the whole of it (``x, y`` may be negative, ``x + w`` past the image),
        with ``"in_image"`` its part inside the image.

    With ``"full"`` only a silhouette that touches the image's border or misses the image can
    be cut by it (a connected mesh projects to a connected silhouette): those instances alone
    are rendered again on a canvas 3x the image's, the image in its middle, as BOP's
    ``calc_gt_info.py`` renders every instance.
    """
    W, H = size
    full = full_masks(renderer, meshes, poses, K, (W, H))
    counts, boxes = [int(m.sum()) for m in full], [_bbox(m) for m in full]
    if mode == "in_image":
        return full, counts, boxes
    K_big = np.asarray(K, dtype=np.float64).copy()
    K_big[0, 2] += W
    K_big[1, 2] += H
    for i, (m, mesh, pose) in enumerate(zip(full, meshes, poses)):
        if m.any() and not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()):
            continue
        big = full_masks(renderer, [mesh], [pose], K_big, (3 * W, 3 * H))[0]
        x, y, w, h = _bbox(big)
        counts[i], boxes[i] = int(big.sum()), ([x - W, y - H, w, h] if w > 0 else [-1, -1, -1, -1])
    return full, counts, boxes


def _background(rng: np.random.Generator, W: int, H: int) -> np.ndarray:
    """Random smooth colour noise for the pixels no mesh covers."""
    small = rng.uniform(0, 1, (max(H // 16, 2), max(W // 16, 2), 3)).astype(np.float32)
    return cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def render_scene(
    out_dir: Path, objects: list[SynthObject], params: SynthParams, rng: np.random.Generator, renderer: Renderer
) -> dict:
    """Render one scene's views into ``out_dir`` (a BOP scene folder); returns its gt/info/camera dicts."""
    W, H, K = params.width, params.height, params.K
    n = len(objects)
    order = rng.permutation(n)[: rng.integers(max(2, n - 1), n + 1)]  # a random subset of 2..n objects
    scene_objs = [objects[i] for i in sorted(order)]
    m2w = _place(scene_objs, rng)
    ground = _ground(rng)
    light_dir = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), 1.0])
    light = {"direction": light_dir / np.linalg.norm(light_dir), "ambient": rng.uniform(0.3, 0.5), "diffuse": rng.uniform(0.5, 0.8), "tint": rng.uniform(0.85, 1.15, 3)}
    meshes = []
    for obj, T in zip(scene_objs, m2w):
        nrm = obj.mesh.vertex_normals @ T[:3, :3].T
        meshes.append(Mesh(obj.mesh.vertices, obj.mesh.faces, _shade(_albedo(obj.mesh), nrm, light)))
    ground_mesh = Mesh(ground.vertices, ground.faces, _shade(_albedo(ground), np.tile([0.0, 0.0, 1.0], (len(ground.vertices), 1)), light))
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    center = np.array([0.0, 0.0, 0.03])
    scene_gt, scene_info, scene_cam = {}, {}, {}
    for im_id in range(params.views):
        if im_id % params.clip_views == 0:  # a random viewpoint (a new camera path)
            az, el, dist = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(20, 60)), rng.uniform(0.45, 0.7)
            target = center + rng.normal(0, 0.02, 3)
            direction = 1.0 if params.clip_views == 1 else rng.choice([-1.0, 1.0])
        else:  # a few degrees further along the path
            az = az + direction * np.deg2rad(rng.uniform(4, 8))
            el = float(np.clip(el + np.deg2rad(rng.uniform(-2, 2)), np.deg2rad(15), np.deg2rad(65)))
            dist = dist * rng.uniform(0.97, 1.03)
            target = target + rng.normal(0, 0.003, 3)
        eye = center + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        R_w2c, t_w2c = look_at(eye, target)
        poses = [(R_w2c @ T[:3, :3], R_w2c @ T[:3, 3] + t_w2c) for T in m2w]
        out = renderer.render([*meshes, ground_mesh], [*poses, (R_w2c, t_w2c)], K, (W, H))
        bg = out.inst < 0
        rgb = np.where(bg[..., None], _background(rng, W, H), out.rgb)
        cv2.imwrite(str(out_dir / "rgb" / f"{im_id:06d}.png"), cv2.cvtColor(np.rint(rgb * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
        depth_units = np.rint(out.depth * 1000.0 / DEPTH_SCALE)
        cv2.imwrite(str(out_dir / "depth" / f"{im_id:06d}.png"), np.clip(depth_units, 0, 65535).astype(np.uint16))
        full, counts_all, boxes_obj = silhouettes(renderer, meshes, poses, K, (W, H), params.gt_info)
        gts, infos = [], []
        for gt_id, (obj, (R, t)) in enumerate(zip(scene_objs, poses)):
            visib = out.inst == gt_id
            cv2.imwrite(str(out_dir / "mask" / f"{im_id:06d}_{gt_id:06d}.png"), full[gt_id].astype(np.uint8) * 255)
            cv2.imwrite(str(out_dir / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png"), visib.astype(np.uint8) * 255)
            n_all, n_vis = counts_all[gt_id], int(visib.sum())
            gts.append({"obj_id": obj.obj_id, "R": R, "t": t})
            infos.append(
                {
                    "bbox_obj": boxes_obj[gt_id] if n_vis or params.gt_info == "in_image" else [-1, -1, -1, -1],  # BOP's: none when unseen
                    "bbox_visib": _bbox(visib),
                    "px_count_all": n_all,
                    "px_count_valid": int((full[gt_id] & (depth_units > 0)).sum()),
                    "px_count_visib": n_vis,
                    "visib_fract": float(n_vis / n_all) if n_all else 0.0,
                }
            )
        scene_gt[im_id], scene_info[im_id] = gts, infos
        scene_cam[im_id] = {"K": K, "depth_scale": DEPTH_SCALE, "R_w2c": R_w2c, "t_w2c": t_w2c}
    bop_io.save_scene_gt(out_dir / "scene_gt.json", scene_gt)
    bop_io.save_scene_gt_info(out_dir / "scene_gt_info.json", scene_info)
    bop_io.save_scene_camera(out_dir / "scene_camera.json", scene_cam)
    return {"gt": scene_gt, "info": scene_info}


def _write_models(root: Path, objects: list[SynthObject]) -> None:
    info = {o.obj_id: models_info_entry(o) for o in objects}
    for sub in ("models", "models_eval"):
        for o in objects:
            bop_io.save_model(root / sub / f"obj_{o.obj_id:06d}.ply", o.mesh)
        bop_io.save_models_info(root / sub / "models_info.json", info)


SPLIT_CODES = {"train_pbr": 0, "test": 1, "val": 2}


def scene_seed(params: SynthParams, split: str, scene_id: int) -> list[int]:
    """The seed of one scene's generator. ``version=2``: ``(seed, split, scene_id)``, so each
    split's scenes are the same whatever the size of the others and runs with different
    ``scenes`` are tested on the same test and val scenes (the default). ``version=1``, the
    old seeding (the runs measured before it, the tests' tiny dataset), is ``(seed, index)``
    over train_pbr, then test, then val: its test and val scenes move with the number of
    train scenes."""
    if params.version == 1:
        offset = {"train_pbr": 0, "test": params.scenes, "val": params.scenes + params.test_scenes}[split]
        return [params.seed, offset + scene_id]
    return [params.seed, SPLIT_CODES[split], scene_id]


def generate(root: str | Path, params: SynthParams = SynthParams(), renderer: Renderer | None = None, progress: Callable[[int, int], None] | None = None) -> Path:
    """Write the dataset under ``root`` (deterministic for ``params``); returns ``root``.

    ``progress(done, total)`` is called after each scene.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    (root / COMPLETE).unlink(missing_ok=True)
    renderer = renderer or make_renderer("auto")
    objects = make_objects(params.num_objects, seed=params.seed)
    _write_models(root, objects)
    bop_io.save_json(root / "camera.json", {"cx": params.K[0, 2], "cy": params.K[1, 2], "fx": params.focal, "fy": params.focal, "width": params.width, "height": params.height, "depth_scale": DEPTH_SCALE})
    total = params.scenes + params.test_scenes + params.val_scenes
    targets = []
    for s in range(total):
        if s < params.scenes:
            split, scene_id = "train_pbr", s
        elif s < params.scenes + params.test_scenes:
            split, scene_id = "test", s - params.scenes
        else:
            split, scene_id = "val", s - params.scenes - params.test_scenes
        rng = np.random.default_rng(scene_seed(params, split, scene_id))
        res = render_scene(root / split / f"{scene_id:06d}", objects, params, rng, renderer)
        if split == "test":
            for im_id, infos in res["info"].items():
                counts: dict[int, int] = {}
                for g, inf in zip(res["gt"][im_id], infos):
                    if inf["visib_fract"] >= params.min_visib_fract:
                        counts[g["obj_id"]] = counts.get(g["obj_id"], 0) + 1
                targets += [{"scene_id": scene_id, "im_id": im_id, "obj_id": o, "inst_count": c} for o, c in sorted(counts.items())]
        if progress:
            progress(s + 1, total)
    bop_io.save_test_targets(root / "test_targets_bop19.json", targets)
    (root / "synth_params.json").write_text(json.dumps({**asdict(params), "renderer": renderer.name}, indent=2))
    (root / COMPLETE).write_text("ok\n")
    return root


def dataset_dir(cache_dir: str | Path, params: SynthParams) -> Path:
    """Where the dataset of ``params`` lives in the cache: ``cache_dir/synth_<key>``."""
    return Path(cache_dir) / f"synth_{params.key()}"


def ensure_dataset(cache_dir: str | Path, params: SynthParams) -> Path:
    """The cached dataset of ``params``, generated first if missing or incomplete."""
    root = dataset_dir(cache_dir, params)
    if (root / COMPLETE).is_file():
        return root
    log.info("generating the synthetic BOP dataset into %s (first use; cached afterwards)", root)
    print(f"generating the synthetic BOP dataset into {root} (first use; cached afterwards)", flush=True)
    return generate(root, params)
