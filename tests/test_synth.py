"""The generated synthetic BOP dataset: geometry, annotations, determinism, cache."""

import hashlib
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from datamodules import bop_io
from datamodules.bop_scenes import relative_motion, scan_split
from datamodules.synth import SynthParams, dataset_dir, ensure_dataset, generate

from .conftest import ROOT
from .synth_fixture import TINY_SYNTH, tiny_synth_root


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tiny_synth_root(tmp_path_factory)


def surface_tree(mesh: trimesh.Trimesh, spacing: float = 3e-4) -> cKDTree:
    n = int(mesh.area / spacing**2)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=0)
    return cKDTree(np.concatenate((pts, mesh.vertices)))


def test_layout_and_models_info(root):
    for p in ("models/models_info.json", "models_eval/models_info.json", "camera.json", "test_targets_bop19.json",
              "train_pbr/000000/scene_gt.json", "train_pbr/000001/scene_camera.json", "test/000000/scene_gt_info.json",
              "train_pbr/000000/rgb/000000.png", "train_pbr/000000/depth/000002.png",
              "train_pbr/000000/mask/000000_000000.png", "train_pbr/000000/mask_visib/000000_000000.png"):
        assert (root / p).is_file(), p
    info = bop_io.load_models_info(root / "models_eval" / "models_info.json")
    assert sorted(info) == [1, 2, 3, 4, 5]
    assert len(info[3]["symmetries_discrete"]) == 3 and not info[3]["symmetries_continuous"]  # brick
    assert len(info[4]["symmetries_continuous"]) == 1  # cone
    assert not len(info[1]["symmetries_discrete"]) and not info[1]["symmetries_continuous"]
    raw = json.loads((root / "models_eval" / "models_info.json").read_text())
    assert 50 < raw["1"]["diameter"] < 400  # millimetres in the file
    for i in info:
        mesh = bop_io.load_model(root / "models_eval" / f"obj_{i:06d}.ply")
        d = np.linalg.norm(mesh.vertices[:, None] - mesh.vertices[None, :: 7], axis=-1).max()
        assert d <= info[i]["diameter"] + 1e-6 and d > 0.95 * info[i]["diameter"]


def test_symmetry_annotations_map_the_model_onto_itself(root):
    info = bop_io.load_models_info(root / "models_eval" / "models_info.json")
    mesh = bop_io.load_model(root / "models_eval" / "obj_000003.ply")
    tree = surface_tree(mesh, 1e-3)
    for T in info[3]["symmetries_discrete"]:
        moved = mesh.vertices @ T[:3, :3].T + T[:3, 3]
        assert tree.query(moved)[0].max() < 2e-3


def test_depth_in_visible_masks_lies_on_the_model_surface(root):
    scenes = scan_split(root, "train_pbr")
    sc = scenes[0]
    trees = {}
    checked = 0
    for im_id, gts in sc.gt.items():
        cam = sc.camera[im_id]
        depth = bop_io.load_depth(sc.path / "depth" / f"{im_id:06d}.png", cam["depth_scale"])
        K = cam["K"]
        for gt_id, g in enumerate(gts):
            mask = cv2.imread(str(sc.path / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE) > 127
            vs, us = np.nonzero(mask)
            if len(us) < 20:
                continue
            z = depth[vs, us].astype(np.float64)
            X = np.stack(((us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z), -1)
            Xm = (X - g["t"]) @ g["R"]  # camera -> model frame
            if g["obj_id"] not in trees:
                trees[g["obj_id"]] = surface_tree(bop_io.load_model(root / "models_eval" / f"obj_{g['obj_id']:06d}.ply"))
            dist = trees[g["obj_id"]].query(Xm)[0]
            assert dist.max() < 1e-3, (im_id, gt_id, dist.max())
            checked += 1
    assert checked >= 6


def _touches_border(mask: np.ndarray) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def test_masks_match_scene_gt_info(root):
    """BOP's calc_gt_info: ``px_count_all`` and ``bbox_obj`` are of the whole silhouette, the part
    outside the image included, so ``visib_fract`` falls with truncation."""
    fracts, truncated = [], 0
    for sc in scan_split(root, "test") + scan_split(root, "train_pbr") + scan_split(root, "val"):
        for im_id, infos in sc.info.items():
            for gt_id, inf in enumerate(infos):
                full = cv2.imread(str(sc.path / "mask" / f"{im_id:06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE) > 127
                vis = cv2.imread(str(sc.path / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png"), cv2.IMREAD_GRAYSCALE) > 127
                assert inf["px_count_visib"] == vis.sum() and (vis <= full).all()
                if full.any() and not _touches_border(full):  # inside the image: nothing cut off
                    assert inf["px_count_all"] == full.sum()
                else:
                    assert inf["px_count_all"] >= full.sum()
                    truncated += inf["px_count_all"] > full.sum()
                assert inf["visib_fract"] == pytest.approx(vis.sum() / max(inf["px_count_all"], 1))
                if vis.any():
                    ys, xs = np.nonzero(vis)
                    assert list(inf["bbox_visib"]) == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
                    x, y, w, h = inf["bbox_obj"]
                    ys, xs = np.nonzero(full)
                    assert x <= xs.min() and y <= ys.min() and x + w >= xs.max() + 1 and y + h >= ys.max() + 1
                else:
                    assert list(inf["bbox_obj"]) == [-1, -1, -1, -1]  # BOP's: no box for an unseen instance
                fracts.append(inf["visib_fract"])
    assert min(fracts) < 0.9  # objects occlude each other
    assert truncated > 0  # and the image's border cuts some


def test_bbox_obj_is_the_projected_model_s_box_beyond_the_image(root):
    """An independent check of the whole silhouette: its box is that of the model's projected
    vertices (a mesh's silhouette has its extremes at vertices), within a few pixels, wherever the
    box lies, outside the image included (a canvas offset gone wrong moves it by the image's size)."""
    info = bop_io.load_models_info(root / "models_eval" / "models_info.json")
    meshes = {i: bop_io.load_model(root / "models_eval" / f"obj_{i:06d}.ply") for i in info}
    outside = 0
    for sc in scan_split(root, "test") + scan_split(root, "train_pbr") + scan_split(root, "val"):
        for im_id, infos in sc.info.items():
            K = sc.camera[im_id]["K"]
            for g, inf in zip(sc.gt[im_id], infos):
                if inf["px_count_visib"] == 0:
                    continue
                X = meshes[g["obj_id"]].vertices @ g["R"].T + g["t"]
                uv = X[:, :2] / X[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
                x, y, w, h = inf["bbox_obj"]
                lo, hi = uv.min(0), uv.max(0) + 1
                assert (np.array([x, y]) >= lo - 1).all() and (np.array([x + w, y + h]) <= hi + 1).all()  # pixel centres inside the projection
                np.testing.assert_allclose([x, y, x + w, y + h], [*lo, *hi], atol=3.0)  # a sharp tip may miss a pixel centre or two
                outside += x < 0 or y < 0 or x + w > TINY_SYNTH.width or y + h > TINY_SYNTH.height
    assert outside > 0


def test_gt_info_in_image_counts_the_pixels_inside_the_image_only(root, tmp_path):
    """``gt_info="in_image"`` (the data before 2026-12-25): the same images and masks, the counts
    and boxes of the silhouette's part inside the image."""
    from dataclasses import replace

    old_params = replace(TINY_SYNTH, gt_info="in_image")
    full_root, old_root = root, generate(tmp_path / "old", old_params)
    assert TINY_SYNTH.key() != old_params.key()  # two caches, never one for the other
    changed = 0
    for split in ("train_pbr", "test", "val"):
        for a, b in zip(scan_split(full_root, split), scan_split(old_root, split)):
            for im_id, infos in b.info.items():
                for gt_id, (inf_old, inf_full) in enumerate(zip(infos, a.info[im_id])):
                    name = f"{im_id:06d}_{gt_id:06d}.png"
                    full = cv2.imread(str(b.path / "mask" / name), cv2.IMREAD_GRAYSCALE) > 127
                    assert (full == (cv2.imread(str(a.path / "mask" / name), cv2.IMREAD_GRAYSCALE) > 127)).all()
                    assert inf_old["px_count_all"] == full.sum() and inf_old["px_count_visib"] == inf_full["px_count_visib"]
                    changed += inf_old["px_count_all"] != inf_full["px_count_all"]
    assert changed > 0
    with pytest.raises(ValueError, match="gt_info"):
        SynthParams(gt_info="visible")


def test_test_targets_list_the_visible_instances(root):
    targets = bop_io.load_test_targets(root / "test_targets_bop19.json")
    sc = scan_split(root, "test")[0]
    expected = {}
    for im_id, infos in sc.info.items():
        for g, inf in zip(sc.gt[im_id], infos):
            if inf["visib_fract"] >= TINY_SYNTH.min_visib_fract:
                expected[(0, im_id, g["obj_id"])] = expected.get((0, im_id, g["obj_id"]), 0) + 1
    assert {(t["scene_id"], t["im_id"], t["obj_id"]): t["inst_count"] for t in targets} == expected


def test_world_poses_are_consistent_across_views(root):
    """Objects are static: T_w2c^-1 T_m2c is the same model-to-world pose in every view."""
    sc = scan_split(root, "train_pbr")[0]
    ref = None
    for im_id, gts in sc.gt.items():
        cam = sc.camera[im_id]
        R_c2w = cam["R_w2c"].T
        poses = [(R_c2w @ g["R"], R_c2w @ (g["t"] - cam["t_w2c"])) for g in gts]
        if ref is None:
            ref = poses
            continue
        for (R, t), (R0, t0) in zip(poses, ref):
            assert np.allclose(R, R0, atol=1e-6) and np.allclose(t, t0, atol=1e-6)


def test_neighbour_motion_warps_a_view_onto_its_neighbour(root):
    sc = scan_split(root, "train_pbr")[0]
    a, b = 0, 1
    T = relative_motion(sc, a, b)
    K = sc.camera[a]["K"]
    da = bop_io.load_depth(sc.path / "depth" / f"{a:06d}.png", sc.camera[a]["depth_scale"])
    db = bop_io.load_depth(sc.path / "depth" / f"{b:06d}.png", sc.camera[b]["depth_scale"])
    ia = cv2.imread(str(sc.path / "rgb" / f"{a:06d}.png")).astype(np.float64)
    ib = cv2.imread(str(sc.path / "rgb" / f"{b:06d}.png")).astype(np.float64)
    vs, us = np.nonzero(da > 0)
    z = da[vs, us].astype(np.float64)
    X = np.stack(((us - K[0, 2]) / K[0, 0] * z, (vs - K[1, 2]) / K[1, 1] * z, z), -1) @ T[:3, :3].T + T[:3, 3]
    uv = np.rint(X[:, :2] / X[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]).astype(int)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < db.shape[1]) & (uv[:, 1] >= 0) & (uv[:, 1] < db.shape[0])
    zb = db[uv[inside, 1], uv[inside, 0]]
    visible = np.abs(zb - X[inside, 2]) < 0.01  # not occluded in view b
    assert visible.mean() > 0.5
    # the warped depth agrees where visible (rounding to pixels: a few mm on slanted surfaces)
    assert np.median(np.abs(zb - X[inside, 2])[visible]) < 2e-3
    # and so do the colours (Lambertian: view-independent appearance)
    diff = np.abs(ia[vs[inside][visible], us[inside][visible]] - ib[uv[inside][visible, 1], uv[inside][visible, 0]]).mean(-1)
    assert np.median(diff) < 12.0  # of 255, texture edges and resampling included


def test_relative_motion_from_object_poses_and_disagreeing_pairs(root):
    sc = scan_split(root, "train_pbr")[0]
    T_cam = relative_motion(sc, 0, 2)
    for c in sc.camera.values():
        c.pop("R_w2c")
        c.pop("t_w2c")
    T_obj = relative_motion(sc, 0, 2)
    assert np.allclose(T_obj, T_cam, atol=1e-6)
    g = sc.gt[2][0]
    g["t"] = g["t"] + np.array([0.05, 0.0, 0.0])  # that object moved: the views disagree
    assert relative_motion(sc, 0, 2) is None


def test_generation_is_deterministic_and_cached(tmp_path, monkeypatch):
    params = SynthParams(scenes=1, test_scenes=0, views=2, width=64, height=48, focal=70.0, num_objects=2, seed=5)

    def digest(root):
        h = hashlib.sha1()
        for p in sorted(root.rglob("*")):
            if p.is_file() and p.suffix in (".png", ".json") and p.name != "synth_params.json":
                h.update(p.relative_to(root).as_posix().encode() + p.read_bytes())
        return h.hexdigest()

    a = generate(tmp_path / "a", params)
    b = generate(tmp_path / "b", params)
    assert digest(a) == digest(b)
    c = generate(tmp_path / "c", SynthParams(**{**params.__dict__, "seed": 6}))
    assert digest(c) != digest(a)
    root = ensure_dataset(tmp_path / "cache", params)
    assert root == dataset_dir(tmp_path / "cache", params) and (root / ".complete").is_file()
    import importlib

    gen = importlib.import_module("datamodules.synth.generate")

    monkeypatch.setattr(gen, "generate", lambda *a, **k: pytest.fail("regenerated a cached dataset"))
    assert ensure_dataset(tmp_path / "cache", params) == root
    assert dataset_dir(tmp_path / "cache", SynthParams(**{**params.__dict__, "views": 3})) != root


def test_clip_views_give_every_view_a_close_neighbour_and_pose_order_finds_it(tmp_path):
    """``clip_views=2``: views 2k and 2k+1 are 4-8 deg apart (one camera path), the paths start
    from independent viewpoints; ``neighbour_order=pose`` picks the path's other view first,
    where the im_id order (a video's) would take the next path's."""
    from datamodules.bop import BOPDataset
    from datamodules.bop_scenes import closest_views, rotation_angle_deg
    from datamodules.registry import ObjectRegistry

    params = SynthParams(scenes=1, test_scenes=0, val_scenes=0, views=6, clip_views=2, width=64, height=48, focal=70.0, num_objects=2, seed=5)
    root = generate(tmp_path / "clips", params)
    sc = scan_split(root, "train_pbr")[0]
    step = [rotation_angle_deg(relative_motion(sc, a, a + 1)) for a in range(5)]
    assert all(3.5 < step[a] < 10 for a in (0, 2, 4))  # within a path (azimuth 4-8 deg, elevation +-2 deg)
    assert all(abs(step[a]) > 10 for a in (1, 3))  # from one path's end to the next path's start: unrelated viewpoints (a near-certain draw)
    for im_id in range(6):
        assert [j for j, _ in closest_views(sc, im_id, 1)] == [im_id ^ 1]
    reg = ObjectRegistry(root)
    by_pose = BOPDataset(root, ["train_pbr"], reg, num_neighbours=1, neighbour_order="pose")
    by_id = BOPDataset(root, ["train_pbr"], reg, num_neighbours=1)
    item = next(i for i, (_, im) in enumerate(by_pose.items) if im == 2)
    assert by_pose[item]["neighbours_im_id"].tolist() == [3] and by_id[item]["neighbours_im_id"].tolist() == [1]
    with pytest.raises(ValueError, match="data.neighbour_order must be im_id|pose"):
        BOPDataset(root, ["train_pbr"], reg, neighbour_order="time")


def test_synth_params_defaults_are_the_config_s():
    """``SynthParams()`` (``dgecn-synth`` without options) is what ``python train.py`` renders:
    ``conf/data/synth.yaml``'s ``synth`` block, key for key (one value, not two that drift)."""
    from dataclasses import asdict
    from pathlib import Path

    from omegaconf import OmegaConf

    block = OmegaConf.to_container(OmegaConf.load(Path(__file__).resolve().parents[1] / "conf" / "data" / "synth.yaml").synth)
    defaults = asdict(SynthParams())
    assert {k: defaults[k] for k in block} == block
    assert set(defaults) - set(block) == {"min_visib_fract"}  # the generated test targets' visibility threshold, not a config key


def test_bad_synth_params():
    with pytest.raises(ValueError, match="views"):
        SynthParams(views=0)
    with pytest.raises(ValueError, match="clip_views"):
        SynthParams(clip_views=0)
    from datamodules.synth import make_objects

    with pytest.raises(ValueError, match="num_objects"):
        make_objects(7)


def test_cli_generates_a_dataset(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "datamodules.synth", "--out", str(tmp_path / "s"), "--scenes", "1", "--test-scenes", "1",
         "--val-scenes", "1", "--views", "2", "--size", "64", "48", "--focal", "70", "--objects", "2", "--seed", "1"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "wrote 6 images (1 train_pbr + 1 test + 1 val" in p.stdout
    assert (tmp_path / "s" / "test" / "000000" / "rgb" / "000001.png").is_file()


def test_the_test_and_val_scenes_do_not_depend_on_the_number_of_train_scenes(tmp_path):
    """Version 2 seeds each scene by (seed, split, scene id): runs that differ in ``scenes`` are
    tested on the same scenes. Version 1 (the old seeding) numbers the scenes across the splits, so
    its test scene 0 with 2 train scenes is the third train scene of a 3-scene set."""
    small = dict(test_scenes=1, val_scenes=1, views=2, width=48, height=36, focal=50.0, num_objects=2, seed=5)

    def digest(root, split, scene):
        h = hashlib.sha1()
        for p in sorted((root / split / f"{scene:06d}").rglob("*")):
            if p.is_file():
                h.update(p.relative_to(root / split / f"{scene:06d}").as_posix().encode() + p.read_bytes())
        return h.hexdigest()

    a = generate(tmp_path / "a", SynthParams(scenes=1, version=2, **small))
    b = generate(tmp_path / "b", SynthParams(scenes=2, version=2, **small))
    assert digest(a, "test", 0) == digest(b, "test", 0) and digest(a, "val", 0) == digest(b, "val", 0)
    assert digest(a, "train_pbr", 0) == digest(b, "train_pbr", 0) and digest(b, "train_pbr", 1) != digest(b, "train_pbr", 0)
    assert digest(a, "test", 0) != digest(a, "train_pbr", 0)
    old2 = generate(tmp_path / "v1_2", SynthParams(scenes=2, version=1, **{**small, "val_scenes": 0}))
    old3 = generate(tmp_path / "v1_3", SynthParams(scenes=3, version=1, **{**small, "test_scenes": 0, "val_scenes": 0}))
    assert digest(old2, "test", 0) == digest(old3, "train_pbr", 2)
    with pytest.raises(ValueError, match="version must be 1 or 2"):
        SynthParams(version=3)
