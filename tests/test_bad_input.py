"""Bad input, gathered: every case must fail with a message that names the file or option and
what was expected (README "Bad input"). Cases tested elsewhere are cited in README too."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException

from datamodules import bop_io
from datamodules.bop import BOPDataModule, BOPDataset
from datamodules.check import check_dataset
from datamodules.evaluate_bop import evaluate_bop_results
from datamodules.evaluate_bop import main as evaluate_main
from datamodules.registry import ObjectRegistry
from datamodules.sphere import SphereDataModule
from dgecn.modules import PnPStage
from dgecn.objects import ObjectModel
from dgecn.pnp import DGPnP, PointNetPnP
from dgecn.run import check_checkpoint

from .bop_fixture import make_tiny_bop
from .conftest import ROOT


def objects():
    return {1: ObjectModel(obj_id=1, points=torch.rand(20, 3), diameter=1.0)}


# ------------------------------------------------------------------ configs
def test_unknown_group_option_lists_the_options():
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        with pytest.raises((MissingConfigException, ConfigCompositionException), match=r"(?s)pvnet.*Available options.*dgpnp"):
            compose("train", overrides=["pnp=pvnet"])


def test_an_added_top_level_key_nothing_reads_fails_at_start(tmp_path):
    # its run directory under tmp_path: the failed start leaves nothing in the checkout's outputs/
    p = subprocess.run([sys.executable, "train.py", "experiment=sphere", "pnp=ransac_epnp", "+extractr=pvnet", f"hydra.run.dir={tmp_path}"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert p.returncode != 0
    assert "'+extractr=pvnet' adds the key 'extractr'" in p.stderr and "'extractor'" in p.stderr


@pytest.mark.parametrize("overrides, key", [(["data=lmo"], "data.root"), (["experiment=depth_refit"], "refit_from")])
def test_a_setting_left_to_the_command_line_fails_at_start_by_name(overrides, key):
    from dgecn.run import build

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[*overrides, "paths.output_dir=unused"])
    with pytest.raises(ValueError, match=rf"^{key} has no value \(\?\?\? in its config\): set it on the command line, {key}=\.\.\.$"):
        build(cfg)


@pytest.mark.parametrize(
    "kw, key",
    [({"batch_size": -1}, "data.batch_size must be >= 1"), ({"batch_size": 2.5}, "data.batch_size must be an integer"),
     ({"num_workers": -2}, "data.num_workers must be >= 0"), ({"scale_jitter": 1.5}, "data.scale_jitter must be <= 1"),
     ({"min_visib_fract": -0.1}, "data.min_visib_fract must be >= 0"), ({"pad_scale": 0}, "data.pad_scale must be > 0"),
     ({"depth_range": [1.0, 0.5]}, "data.depth_range must be"), ({"crop_size": "big"}, "data.crop_size must be an integer")],
)
def test_bop_datamodule_sizes_and_ratios_are_checked_by_key(root, kw, key):
    with pytest.raises(ValueError, match=key):
        BOPDataModule(root=str(root), **kw)


def test_sphere_sizes_are_checked_by_key():
    with pytest.raises(ValueError, match="data.batch_size must be >= 1"):
        SphereDataModule(batch_size=0)
    with pytest.raises(ValueError, match="data.train_outlier_max"):
        SphereDataModule(train_outlier_max=1.5)


def test_head_and_module_options_are_checked_by_name():
    with pytest.raises(ValueError, match="pnp.translation must be one of"):
        PointNetPnP(translation="roi")
    with pytest.raises(ValueError, match="pnp.k must be >= 1"):
        DGPnP(k=0)
    with pytest.raises(ValueError, match="model.scheduler_interval must be 'step' or 'epoch'"):
        PnPStage(head=DGPnP(), objects=objects(), scheduler_interval="hour")
    with pytest.raises(ValueError, match="model.rotation_term must be >= 0"):
        PnPStage(head=DGPnP(), objects=objects(), rotation_term=-1)


# ------------------------------------------------------------------ data
def test_missing_root_and_split(tmp_path, root):
    with pytest.raises(FileNotFoundError, match=r"data.root=.*nope does not exist"):
        BOPDataModule(root=str(tmp_path / "nope"))
    with pytest.raises(FileNotFoundError, match=r"split 'train_real' not found"):
        BOPDataset(root, ["train_real"], ObjectRegistry(root))


def test_empty_split_names_the_split(copy):
    empty = copy / "empty"
    (empty / "000000" / "rgb").mkdir(parents=True)
    bop_io.save_scene_gt(empty / "000000" / "scene_gt.json", {})
    bop_io.save_scene_camera(empty / "000000" / "scene_camera.json", {})
    with pytest.raises(ValueError, match=r"empty: no image with an annotated instance"):
        BOPDataset(copy, ["empty"], ObjectRegistry(copy))


def test_corrupt_json_names_the_file(copy):
    (copy / "test" / "000000" / "scene_camera.json").write_text("[1, 2")
    with pytest.raises(bop_io.BOPFormatError, match=r"test/000000/scene_camera.json"):
        BOPDataset(copy, ["test"], ObjectRegistry(copy))


def test_corrupt_ply_names_the_file(copy):
    (copy / "models_eval" / "obj_000002.ply").write_bytes(b"ply\nformat garbage\n")
    with pytest.raises(bop_io.BOPFormatError, match=r"obj_000002.ply"):
        ObjectRegistry(copy)


def test_unknown_obj_id_in_the_config_names_it(copy):
    with pytest.raises(ValueError, match=r"99"):
        ObjectRegistry(copy, obj_ids=[1, 99])


def test_check_decodes_every_image_and_reports_a_truncated_png(copy):
    png = next((copy / "test" / "000000" / "rgb").glob("*.png"))
    png.write_bytes(png.read_bytes()[:200])
    summary = check_dataset(copy, "test")
    assert any(str(png) in p and "not a readable image" in p for p in summary["problems"])


# ------------------------------------------------------------------ checkpoints
def test_missing_truncated_and_foreign_checkpoints(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"ckpt_path=.*missing.ckpt: no such file"):
        check_checkpoint(tmp_path / "missing.ckpt")
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError, match=r"junk.ckpt: not a torch state-dict file .*not a checkpoint of this project") as e:
        check_checkpoint(junk)
    assert "weights_only" not in str(e.value)
    plain = tmp_path / "plain.pt"
    torch.save({"w": torch.zeros(2)}, plain)
    with pytest.raises(ValueError, match=r"plain.pt: not a checkpoint of this project \(no state_dict"):
        check_checkpoint(plain)


def test_a_checkpoint_of_another_head_names_both():
    module = PnPStage(head=DGPnP(), objects=objects())
    with pytest.raises(ValueError, match=r"(?s)written by .*PointNetPnP.*config builds .*DGPnP"):
        module.on_load_checkpoint({"dgecn_parts": {**module.parts(), "head": "PointNetPnP"}})


# ------------------------------------------------------------------ results CSV
def test_results_csv_wrong_header_and_nan(tmp_path):
    make_tiny_bop(tmp_path)
    bad = tmp_path / "bad.csv"
    bad.write_text("scene,image,obj\n1,2,3\n")
    with pytest.raises(bop_io.BOPFormatError, match=r"bad.csv.*header must be scene_id,im_id,obj_id,score,R,t,time"):
        evaluate_bop_results(tmp_path, bad, "lmo")
    nan = tmp_path / "nan.csv"
    nan.write_text("scene_id,im_id,obj_id,score,R,t,time\n2,0,1,0.5,1 0 0 0 1 0 0 0 1,0 0 nan,-1\n")
    with pytest.raises(bop_io.BOPFormatError, match=r"nan.csv.*line 2: non-finite"):
        evaluate_bop_results(tmp_path, nan, "lmo")


def test_results_csv_unknown_objects_and_duplicates_are_reported(tmp_path, capsys):
    meta = make_tiny_bop(tmp_path)
    g = meta["gt"][0][0]
    rows = [bop_io.BOPResult(2, 0, 1, 0.9, g["R"], g["t"]), bop_io.BOPResult(2, 0, 1, 0.9, g["R"], g["t"]),
            bop_io.BOPResult(2, 0, 42, 0.9, g["R"], g["t"])]
    bop_io.save_bop_results(tmp_path / "res.csv", rows)
    out = evaluate_bop_results(tmp_path, tmp_path / "res.csv")  # no --dataset: names and symmetries from models_info.json
    assert any("objects [42]" in w for w in out["warnings"]) and any("1 rows repeat" in w for w in out["warnings"])
    assert out["symmetric"] == [10]  # the cylinder has a continuous symmetry in models_info.json
    assert evaluate_main(["--root", str(tmp_path), "--results", str(tmp_path / "res.csv"), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    assert "warning:" in capsys.readouterr().err


def test_results_csv_missing_file_is_a_clean_cli_error(tmp_path, capsys):
    make_tiny_bop(tmp_path)
    assert evaluate_main(["--root", str(tmp_path), "--results", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o")]) == 2
    assert "none.csv" in capsys.readouterr().err


# ------------------------------------------------------------------ predict inputs
def test_predict_rejects_a_checkpoint_of_a_pnp_stage_and_a_missing_config(tmp_path):
    from omegaconf import OmegaConf

    from datamodules.predict import load_camera, load_run_model

    ck = tmp_path / "run" / "checkpoints" / "last.ckpt"
    ck.parent.mkdir(parents=True)
    torch.save({"state_dict": {}, "dgecn_parts": {"head": "PointNetPnP"}}, ck)
    with pytest.raises(FileNotFoundError, match=r"\.hydra/config.yaml is missing"):
        load_run_model(ck)
    (tmp_path / "run" / ".hydra").mkdir()
    OmegaConf.save(OmegaConf.create({"model": {"_target_": "dgecn.modules.PnPStage"}, "paths": {"output_dir": "x"}}), tmp_path / "run" / ".hydra" / "config.yaml")
    with pytest.raises(ValueError, match=r"checkpoint of dgecn.modules.PnPStage .*needs a model that estimates poses from images"):
        load_run_model(ck)
    bad = tmp_path / "cam.json"
    bad.write_text('{"f": 1}')
    with pytest.raises(ValueError, match=r"cam.json: expected fx, fy, cx, cy"):
        load_camera(bad)


@pytest.mark.parametrize(("extractor", "pnp", "message"), [
    ("gdrnet", ["pnp=pvnet_uncertainty"], r"UncertaintyPnP needs keypoint groups .* extractor GDRNetExtractor gives a dense 3D point"),
    ("pvnet", ["pnp=patch", "pnp.in_channels=69"], r"PatchPnP reads dense maps \(pnp.in_channels=69\), but extractor PVNetExtractor gives none"),
    ("gdrnet", ["pnp=patch", "pnp.in_channels=27"], r"PatchPnP reads 27 map channels .* extractor GDRNetExtractor gives 69: set pnp.in_channels=69"),
    ("pvnet", ["pnp=dgpnp", "pnp.translation=depth", "pnp.use_depth=false"], r"DGPnP with pnp.translation=depth reads the hypotheses' depth, but extractor PVNetExtractor gives none"),
    ("segdriven", ["pnp=dgpnp", "pnp.translation=depth", "pnp.use_depth=false"], r"DGPnP with pnp.translation=depth .* extractor SegDrivenExtractor gives none"),
])
def test_a_head_that_cannot_read_the_extractor_fails_at_build_time_naming_both(dm, extractor, pnp, message):
    from hydra.utils import instantiate

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"extractor={extractor}", *pnp, "extractor/backbone=resnet", "extractor.backbone.width=0.25", "paths.output_dir=unused"])
    with pytest.raises(ValueError, match=message):
        instantiate(cfg.model, _partial_=True)(objects=dm.objects)
