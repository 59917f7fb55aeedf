"""BOPDataModule, ObjectRegistry, crops and the dataset checker on a generated tiny dataset."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from datamodules import bop_io
from datamodules.augment import Augment
from datamodules.bop import BOPDataModule, BOPDataset, collate_bop
from datamodules.check import check_dataset
from datamodules.crops import crop_affine, crop_image
from datamodules.registry import ObjectRegistry
from dgecn.extractors import SimulatedExtractor
from dgecn.pnp import RansacEPnP

from .conftest import ROOT


def test_crop_and_k_crop_agree():
    """A 3D point projected with K_crop lands where the crop put the image's pixel."""
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    X = np.array([0.031, -0.022, 0.6])
    u, v = (K @ X)[:2] / X[2]
    img = np.zeros((240, 320), np.float32)
    yy, xx = np.mgrid[:240, :320]
    img[:] = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * 3.0**2))  # a blob centred on the projection
    A = crop_affine(np.array([u + 7.3, v - 4.1]), 83.0, 128)
    crop = crop_image(img, A, 128)
    yy, xx = np.mgrid[:128, :128]
    w = crop / crop.sum()
    centroid = np.array([(w * xx).sum(), (w * yy).sum()])
    uv_crop = (A @ K @ X)[:2] / X[2]
    assert np.abs(centroid - uv_crop).max() < 0.05


def test_registry_points_keypoints_symmetries_and_cache(root):
    reg = ObjectRegistry(root, num_keypoints=8, num_regions=16)
    assert reg.obj_ids == [1, 2, 3, 4, 5]
    obj = reg[3]
    assert obj.symmetric and obj.sym_R.shape[0] == 4  # identity + three 180-degree flips
    assert reg[4].symmetric and reg[4].sym_R.shape[0] > 100  # sampled continuous symmetry
    assert not reg[1].symmetric
    assert obj.keypoints.shape == (9, 3) and torch.allclose(obj.keypoints[-1], torch.zeros(3), atol=1e-4)  # + centre
    assert obj.points.abs().max() < 0.1  # metres
    cache = json.loads((root / "models_eval" / "keypoints_fps.json").read_text())
    assert len(cache["3"]["fps8"]) == 8 and len(cache["3"]["regions16"]) == 16
    again = ObjectRegistry(root, num_keypoints=8, num_regions=16)
    assert torch.equal(again[3].keypoints, obj.keypoints)
    with pytest.raises(ValueError, match=r"object id\(s\) \[42\] not in .*models_info.json"):
        ObjectRegistry(root, obj_ids=[1, 42])
    with pytest.raises(KeyError, match="not in this dataset"):
        reg[9]


def test_datamodule_batches_instances_with_targets(root):
    dm = BOPDataModule(root=str(root), batch_size=3, augment={}, num_neighbours=2)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    B = batch["rgb"].shape[0]
    assert B == 3 and batch["rgb"].shape[1:] == (3, 120, 160)
    inst, idx = batch["inst"], batch["inst_image"]
    n = idx.shape[0]
    assert n >= B and idx.max() == B - 1
    assert inst["rgb_crop"].shape == (n, 3, 256, 256) and inst["xyz"].shape == (n, 3, 64, 64)
    assert inst["kp2d"].shape == (n, 9, 2) and inst["regions"].shape == (n, 64, 64)
    assert batch["neighbours_rgb"].shape == (B, 2, 3, 120, 160) and batch["neighbours_valid"].all()
    assert inst["kp3d"].shape == (n, 9, 3) and torch.equal(inst["kp3d"][0], dm.objects[int(inst["obj_id"][0])].keypoints)
    # the collate returns tensors only (what an extractor makes of them is the model's business)
    assert all(isinstance(v, torch.Tensor) for k, v in batch.items() if k != "inst")
    assert all(isinstance(v, torch.Tensor) for v in inst.values())


def test_crop_targets_agree_with_the_renderer(root):
    """xyz map from depth == the renderer's xyz; keypoints project into the crop where the
    crop sees them; region labels are the nearest FPS region."""
    ds = BOPDataset(root, ["test"], ObjectRegistry(root, num_regions=16), out_size=64)
    item = ds[0]
    checked = 0
    for inst in item["instances"]:
        K_out = inst["K_out"].double().numpy()
        R, t = inst["R"].double().numpy(), inst["t"].double().numpy()
        m = inst["mask_visib"].numpy()
        if m.sum() < 30:
            continue
        rendered = ds._render_xyz(int(inst["obj_id"]), R, t, K_out, 64)
        xyz = inst["xyz"].numpy().transpose(1, 2, 0)
        both = m & (np.abs(rendered).sum(-1) > 0)
        assert both.mean() > 0.9 * m.mean()
        err = np.linalg.norm(xyz[both] - rendered[both], axis=-1)
        assert np.median(err) < 1e-3  # from GT depth vs rendered: same surface
        # keypoint projections with K_crop, scaled to the 64-px maps, match K_out's
        kp3d = ds.registry[int(inst["obj_id"])].keypoints.double().numpy() @ R.T + t
        uv_out = (kp3d @ K_out.T)[:, :2] / (kp3d @ K_out.T)[:, 2:]
        assert np.allclose(inst["kp2d"].double().numpy() * 64 / 256, uv_out, atol=1e-3)
        # a visible surface keypoint is what the renderer sees at its projected pixel
        px = 0.5 * (inst["roi_scale"].item() / 64) * float(t[2]) / K_out[0, 0] * 64 / inst["roi_scale"].item() * 2
        for X_m, (u, v) in zip(ds.registry[int(inst["obj_id"])].keypoints.double().numpy()[:-1], uv_out[:-1]):
            ui, vi = int(round(u)), int(round(v))
            if 0 <= ui < 64 and 0 <= vi < 64 and m[vi, ui] and np.abs(rendered[vi, ui]).sum() > 0:
                X_c = R @ X_m + t
                z_seen = (R @ rendered[vi, ui] + t)[2]
                if abs(X_c[2] - z_seen) < 2e-3:  # the keypoint is the surface seen there (not hidden, not at an edge)
                    assert np.linalg.norm(rendered[vi, ui] - X_m) < 4 * px + 2e-3
        regions = inst["regions"].numpy()
        centres = ds.registry.objects[int(inst["obj_id"])].regions.numpy()
        vs, us = np.nonzero(both)
        d2 = ((xyz[vs, us][:, None] - centres[None]) ** 2).sum(-1)
        assert (regions[vs, us] == d2.argmin(1)).all()
        checked += 1
    assert checked >= 1


def test_simulated_hypotheses_give_the_pose_to_ransac(root):
    dm = BOPDataModule(root=str(root), batch_size=2)
    dm.setup("test")
    batch = next(iter(dm.test_dataloader()))
    ext = SimulatedExtractor(num=32, test_sigma=0.0, test_outlier_ratio=0.0).eval()
    corr = ext.correspondences(ext(batch), batch)
    assert corr.x2d.shape == (batch["inst_image"].shape[0], 8, 32, 2) and corr.feat.shape[-1] == 6
    est = RansacEPnP()(corr)
    assert est.valid.all()
    assert torch.allclose(est.t, batch["inst"]["t"], atol=1e-4)
    assert corr.inlier.all() and (corr.feat[..., 2] > 0).float().mean() > 0.5  # depth read at the hypotheses


def test_simulated_draws_are_fixed_per_instance_in_eval_and_fresh_in_training(root):
    dm = BOPDataModule(root=str(root), batch_size=2)
    dm.setup("test")
    pair = next(iter(dm.test_dataloader()))
    ds = dm.test_dataloader().dataset
    single = collate_bop([ds[0]])
    ext = SimulatedExtractor(num=16, test_sigma=3.0, test_outlier_ratio=0.25).eval()
    n0 = single["inst_image"].shape[0]
    out_pair, out_single = ext(pair), ext(single)
    # the first image's instances get the same hypotheses whatever batch they are in
    assert torch.equal(out_pair["x2d"][:n0], out_single["x2d"]) and torch.equal(out_pair["inlier"][:n0], out_single["inlier"])
    assert (~out_single["inlier"]).sum(-1).eq(4).all()  # round(0.25 x 16) outliers per keypoint
    ext.train()
    assert not torch.equal(ext(single)["x2d"], ext(single)["x2d"])
    with pytest.raises(ValueError, match="outlier_ratio"):
        SimulatedExtractor(outlier_ratio=(0.5, 0.2))


def test_augmentation_only_in_training(root):
    reg = ObjectRegistry(root)
    plain = BOPDataset(root, ["train_pbr"], reg, train=False)[0]["rgb"]
    aug = BOPDataset(root, ["train_pbr"], reg, train=True, augment=Augment(color_prob=1.0, noise_prob=1.0, bg_prob=1.0))[0]["rgb"]
    again = BOPDataset(root, ["train_pbr"], reg, train=False)[0]["rgb"]
    assert torch.equal(plain, again) and not torch.allclose(plain, aug, atol=0.01)
    assert aug.min() >= 0 and aug.max() <= 1


def test_an_augmented_item_keeps_its_stored_image_for_the_photometric_loss(root):
    """The neighbour views are not augmented, so the photometric target must not be either:
    an augmented training item carries ``rgb_unaugmented`` (the stored image), and the batch
    stacks it; without augmentation there is no such key."""
    reg = ObjectRegistry(root)
    plain = BOPDataset(root, ["train_pbr"], reg, train=False)[0]
    ds = BOPDataset(root, ["train_pbr"], reg, train=True, augment=Augment(color_prob=1.0, noise_prob=1.0, bg_prob=1.0), num_neighbours=2)
    item = ds[0]
    assert torch.equal(item["rgb_unaugmented"], plain["rgb"]) and not torch.allclose(item["rgb"], plain["rgb"], atol=0.01)
    assert "rgb_unaugmented" not in plain and "rgb_unaugmented" not in BOPDataset(root, ["train_pbr"], reg, train=True)[0]
    batch = collate_bop([item, ds[1]])
    assert batch["rgb_unaugmented"].shape == batch["rgb"].shape and torch.equal(batch["rgb_unaugmented"][0], plain["rgb"])
    assert "rgb_unaugmented" not in collate_bop([plain])


def test_missing_root_split_and_files_name_what_was_expected(copy, tmp_path):
    reg = ObjectRegistry(copy)
    with pytest.raises(FileNotFoundError, match=r"data.root=.*nope does not exist.*models_eval"):
        BOPDataset(tmp_path / "nope", ["test"], reg)
    with pytest.raises(FileNotFoundError, match=r"split 'train_real' not found: no folder .*train_real \(the root has \[.*'test'"):
        BOPDataset(copy, ["train_real"], reg)
    with pytest.raises(FileNotFoundError, match="no models_info.json"):
        ObjectRegistry(tmp_path)
    (copy / "test" / "000000" / "scene_gt.json").write_text("{not json")
    with pytest.raises(bop_io.BOPFormatError, match=r"test/000000/scene_gt.json"):
        BOPDataset(copy, ["test"], reg)
    (copy / "train_pbr" / "000000" / "rgb" / "000001.png").unlink()
    with pytest.raises(bop_io.BOPFormatError, match=r"train_pbr/000000/rgb: image 000001 of scene_gt.json is missing"):
        BOPDataset(copy, ["train_pbr"], reg)
    with pytest.raises(ValueError, match="data.root is required"):
        BOPDataModule(dataset="lmo", root=None)


def test_unknown_object_ids_and_invisible_instances(copy):
    info = bop_io.load_models_info(copy / "models_eval" / "models_info.json")
    del info[5]
    bop_io.save_models_info(copy / "models_eval" / "models_info.json", info)
    reg = ObjectRegistry(copy)
    gt_info_path = copy / "test" / "000000" / "scene_gt_info.json"
    gi = bop_io.load_scene_gt_info(gt_info_path)
    for g in gi[0]:
        g.update(px_count_visib=0, visib_fract=0.0, bbox_visib=[-1, -1, -1, -1])
    bop_io.save_scene_gt_info(gt_info_path, {k: [{**g, "bbox_obj": list(map(int, g["bbox_obj"])), "bbox_visib": list(map(int, g["bbox_visib"]))} for g in v] for k, v in gi.items()})
    ds = BOPDataset(copy, ["test"], reg)
    assert ds.skipped_instances == len(gi[0]) - sum(g["obj_id"] == 5 for g in bop_io.load_scene_gt(copy / "test" / "000000" / "scene_gt.json")[0])
    assert 5 in ds.unknown_objects
    assert all(im != 0 for _, im in ds.items)  # the image with no visible instance is left out
    for i in range(len(ds)):
        assert all(int(x["obj_id"]) != 5 for x in ds[i]["instances"])
    collate_bop([ds[0], ds[1]])


def test_check_cli_on_a_split_without_depth_or_masks(copy, tmp_path):
    sc = copy / "test" / "000000"
    for sub in ("depth", "mask", "mask_visib"):
        shutil.rmtree(sc / sub)
    (sc / "scene_gt_info.json").unlink()
    s = check_dataset(copy, "test", tmp_path / "ov", overlays=2)
    assert s["problems"] == [] and s["images"] == 3 and s["modalities"]["depth"] == "0/3"
    assert len(s["overlays"]) == 2 and all((tmp_path / "ov").glob("*.png"))
    # the reader copes too: boxes from the projected models, no masks, no depth
    ds = BOPDataset(copy, ["test"], ObjectRegistry(copy), xyz_maps="render")
    item = ds[0]
    assert not item["has_depth"] and item["instances"] and not item["instances"][0]["has_mask"]
    assert item["instances"][0]["xyz"].abs().sum() > 0  # rendered
    p = subprocess.run([sys.executable, "-m", "datamodules.check", "--root", str(copy), "--split", "test", "--out", str(tmp_path / "o2")],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "modalities: depth 0/3" in p.stdout and p.stdout.strip().endswith("ok")
    bad = subprocess.run([sys.executable, "-m", "datamodules.check", "--root", str(tmp_path / "missing")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1 and "does not exist" in bad.stderr


def test_data_synth_config_trains_a_head(root, tmp_path):
    from hydra import compose, initialize_config_dir

    from dgecn.run import train

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"data.root={root}", "data=synth", "model=pnp_stage", "extractor=simulated", "pnp=pointnet", "debug=fdr", "logger=csv", "trainer=cpu",
                                          f"paths.output_dir={tmp_path}", "data.batch_size=2", "extractor.num=16"])
    m = train(cfg)
    assert m["per_condition"][0]["split"] == "test" and m["per_condition"][0]["n"] > 0


def test_pose_overlays_use_each_instance_image(root):
    from callbacks.pose_images import PoseImageLogger

    dm = BOPDataModule(root=str(root), batch_size=2)
    dm.setup("test")
    batch = next(iter(dm.test_dataloader()))
    last = int(batch["inst_image"].shape[0]) - 1
    bg = PoseImageLogger()._background(None, batch, last)
    img = batch["rgb"][batch["inst_image"][last]].permute(1, 2, 0).numpy()
    assert bg.shape == (120, 160, 3) and np.array_equal(bg, img)


def _image_keys(ds) -> set[tuple[str, int, int]]:
    return {(ds.scenes[si].split, ds.scenes[si].scene_id, im) for si, im in ds.items}


def test_validation_never_sees_the_test_images(root):
    dm = BOPDataModule(root=str(root), batch_size=2)  # synth: its own val scenes
    dm.setup("fit")
    dm.setup("test")
    val, test, train = _image_keys(dm.val_set), _image_keys(dm.test_set), _image_keys(dm.train_set)
    assert val and test and not (val & test) and not (val & train)
    assert {k[0] for k in val} == {"val"}


def test_holdout_validation_takes_training_scenes_away_from_training(root):
    dm = BOPDataModule(root=str(root), batch_size=2, val_split="holdout", val_holdout_scenes=1)
    dm.setup("fit")
    dm.setup("test")
    val, train, test = _image_keys(dm.val_set), _image_keys(dm.train_set), _image_keys(dm.test_set)
    assert val and train and not (val & train) and not (val & test)
    assert {(k[0], k[1]) for k in val} == {("train_pbr", max(k[1] for k in val | train))}  # the last training scene
    with pytest.raises(ValueError, match="val_holdout_scenes=5"):
        BOPDataModule(root=str(root), val_split="holdout", val_holdout_scenes=5).setup("fit")


def test_val_image_stride_reads_every_nth_image_of_each_val_scene(root):
    full = BOPDataModule(root=str(root), batch_size=2, val_split="holdout", val_holdout_scenes=1)
    every2 = BOPDataModule(root=str(root), batch_size=2, val_split="holdout", val_holdout_scenes=1, val_image_stride=2)
    full.setup("fit")
    every2.setup("fit")
    ims = sorted(im for _, im in full.val_set.items)
    assert len(ims) >= 3
    assert sorted(im for _, im in every2.val_set.items) == ims[::2]
    assert _image_keys(every2.train_set) == _image_keys(full.train_set)  # training reads every image
    with pytest.raises(ValueError, match="data.val_image_stride"):
        BOPDataModule(root=str(root), val_image_stride=0)
