import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dgecn.run import evaluate, train

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "data=sphere",
    "model=pnp_stage",
    "extractor=simulated",
    "data.num_train=16",
    "data.num_val=8",
    "data.num_test=8",
    "data.batch_size=8",
    "data.test_sigmas=[0,6]",
    "data.test_outlier_ratio=0.1",
    "logger=csv",
    "trainer=cpu",
]


def cfg_for(name: str, tmp_path: Path, overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(name, overrides=[*TINY, f"paths.output_dir={tmp_path}", *overrides])


def read_metrics(path: Path) -> dict:
    return json.loads((path / "metrics.json").read_text())


def test_train_fast_dev_run_writes_metrics(tmp_path):
    cfg = cfg_for("train", tmp_path, ["pnp=pointnet", "debug=fdr"])
    train(cfg)
    m = read_metrics(tmp_path)
    assert m["task_name"] == "train"
    rows = m["per_condition"]
    assert [(r["sigma"], r["outlier_ratio"]) for r in rows] == [(0.0, 0.1), (6.0, 0.1)]
    for r in rows:
        assert set(r) >= {"sigma", "outlier_ratio", "add_mean", "add_recall_0.1d", "rep_recall_5px", "n"}
        assert r["n"] == 8 and r["add_mean"] > 0
    assert "train/loss" in m["fit"]["last_train"] and "val/add_mean" in m["fit"]["last_val"]


@pytest.mark.parametrize(("pnp", "head", "trains"), [("ransac_epnp", "RansacEPnP", False), ("pointnet", "PointNetPnP", True), ("bpnp", "BPnP", False),
                                                 ("pvnet_uncertainty", "UncertaintyPnP", False)])
def test_the_model_config_builds_every_part_and_says_whether_it_trains(tmp_path, pnp, head, trains):
    """``instantiate(cfg.model)`` builds the head from ``head: ${pnp}``; build() knows no parts."""
    from hydra.utils import instantiate

    from datamodules.sphere import SphereDataModule

    cfg = cfg_for("train", tmp_path, [f"pnp={pnp}"])
    model = instantiate(cfg.model, _partial_=True)(objects=SphereDataModule(num_train=1).objects)
    assert type(model.head).__name__ == head and model.trains is trains
    # a head option reaches the model through the interpolation
    if pnp == "pointnet":
        cfg = cfg_for("train", tmp_path, [f"pnp={pnp}", "pnp.hidden=24"])
        assert instantiate(cfg.model, _partial_=True)(objects=SphereDataModule(num_train=1).objects).head.point_mlp[0].out_features == 24


def test_eval_ransac_epnp_without_checkpoint(tmp_path):
    cfg = cfg_for("eval", tmp_path, ["pnp=ransac_epnp", "data.test_sigmas=[0]"])
    evaluate(cfg)
    (row,) = read_metrics(tmp_path)["per_condition"]
    assert row["sigma"] == 0.0 and row["n"] == 8
    assert row["add_recall_0.1d"] == 100.0 and row["add_mean"] < 1e-3


def test_eval_learned_head_needs_a_checkpoint(tmp_path):
    with pytest.raises(ValueError, match="ckpt_path"):
        evaluate(cfg_for("eval", tmp_path, ["pnp=pointnet"]))
    with pytest.raises(FileNotFoundError, match="missing.ckpt: no such file"):
        evaluate(cfg_for("eval", tmp_path, ["pnp=pointnet", f"ckpt_path={tmp_path / 'missing.ckpt'}"]))


def test_checkpoint_round_trip_reproduces_test_metrics(tmp_path):
    run = tmp_path / "run"
    cfg = cfg_for("train", run, ["pnp=pointnet", "trainer.max_epochs=1", "callbacks=default", "callbacks.rich_progress_bar=null"])
    train(cfg)
    trained = read_metrics(run)
    ckpt = Path(trained["best_ckpt"])
    assert ckpt.is_file() and (run / "checkpoints" / "last.ckpt").is_file()
    ev = tmp_path / "eval"
    evaluate(cfg_for("eval", ev, ["pnp=pointnet", f"ckpt_path={ckpt}"]))
    again = read_metrics(ev)["per_condition"]
    for a, b in zip(trained["per_condition"], again):
        assert a["add_mean"] == pytest.approx(b["add_mean"], rel=1e-5)
    # a checkpoint of another head: an error naming both, before any state-dict traceback
    with pytest.raises(ValueError, match=r"head: checkpoint PointNetPnP vs config PatchPnP"):
        evaluate(cfg_for("eval", tmp_path / "wrong", ["pnp=patch", f"ckpt_path={ckpt}"]))


def run_cli(*args: str, cwd: Path = ROOT, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``python *args`` in ``cwd``; ``env``: variables set on top of this process's."""
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=600,
                          env=None if env is None else {**os.environ, **env})


def test_wrong_group_option_lists_the_valid_ones():
    p = run_cli("train.py", "pnp=nope")
    assert p.returncode != 0
    assert "Could not find 'pnp/nope'" in p.stderr
    assert "pointnet" in p.stderr and "ransac_epnp" in p.stderr
    # an extractor that does not exist (yet) fails with the list of the ones that do
    p = run_cli("train.py", "extractor=nope")
    assert p.returncode != 0 and "Could not find 'extractor/nope'" in p.stderr
    assert all(name in p.stderr for name in ("dgecn", "gdrnet", "pvnet", "segdriven", "simulated"))


@pytest.mark.parametrize(("extractor", "xyz_maps", "made"), [("dgecn", "auto", False), ("gdrnet", "auto", True), ("dgecn", "depth", True)])
def test_the_datamodule_makes_the_xyz_targets_only_for_a_model_that_reads_them(tmp_path_factory, tmp_path, extractor, xyz_maps, made):
    """``data.xyz_maps=auto`` makes GDR-Net's per-instance xyz / region maps only when the model
    reads them (``build`` tells the datamodule); an explicit mode makes them anyway."""
    from dgecn.run import build

    from .synth_fixture import tiny_synth_root

    root = tiny_synth_root(tmp_path_factory)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"data.root={root}", "data=synth", "model=dgecn", f"extractor={extractor}", "pnp=bpnp", "logger=csv",
                                          f"paths.output_dir={tmp_path}", f"data.xyz_maps={xyz_maps}", "extractor/backbone=resnet",
                                          "extractor.backbone.width=0.25", "extractor.roi_size=64", "extractor.out_size=16"])
    dm, model, _ = build(cfg)
    assert model.reads_xyz_targets == (extractor == "gdrnet") and dm.xyz_targets_wanted == (extractor == "gdrnet")
    dm.setup("fit")
    inst = [i for k in range(len(dm.train_set)) for i in dm.train_set[k]["instances"]]
    assert bool(sum(float(i["xyz"].abs().sum()) for i in inst) > 0) == made
    assert bool(any((i["regions"] >= 0).any() for i in inst)) == made


def test_the_lite2_backbone_group_builds_dgecn_on_its_packaged_imagenet_weights(tmp_path_factory, tmp_path):
    """``extractor/backbone=efficientnet_lite2`` (the extra ``lite``, in ``dev``): the extractor's
    FPN takes Lite2's channels and ``build`` loads the wheel's ImageNet weights into it."""
    import torch

    from dgecn.run import build, packaged_weights_path

    from .synth_fixture import tiny_synth_root

    root = tiny_synth_root(tmp_path_factory)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"data.root={root}", "data=synth", "extractor/backbone=efficientnet_lite2", "logger=csv",
                                          f"paths.output_dir={tmp_path}", "extractor.roi_size=64", "extractor.out_size=16"])
    _, model, _ = build(cfg)
    bb = model.extractor.backbone
    assert bb.variant == 2 and bb.channels == (24, 48, 120, 352)
    state = torch.load(packaged_weights_path("efficientnet_lite2"), map_location="cpu", weights_only=True)
    assert torch.equal(bb.state_dict()["_blocks.20._project_conv.weight"], state["_blocks.20._project_conv.weight"])


@pytest.mark.parametrize(("extractor", "pnp"), [("dgecn", "dgpnp"), ("dgecn", "ransac_epnp"), ("dgecn", "patch"), ("pvnet", "dgpnp"), ("pvnet", "pvnet_uncertainty"),
                                            ("segdriven", "pointnet"), ("gdrnet", "patch"), ("gdrnet", "bpnp")])
def test_dgecn_trains_and_tests_from_images_with_any_head(tmp_path_factory, tmp_path, extractor, pnp):
    """model=dgecn with an image extractor: one batch of training, validation and test on
    images, metrics per object, a BOP results CSV for the instances found."""
    from .synth_fixture import tiny_synth_root

    root = tiny_synth_root(tmp_path_factory)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"data.root={root}", "data=synth", "model=dgecn", f"extractor={extractor}", f"pnp={pnp}", "debug=fdr",
                                          "logger=csv", "trainer=cpu", f"paths.output_dir={tmp_path}", "data.batch_size=2",
                                          "extractor/backbone=resnet", "extractor.backbone.width=0.25", "extractor.roi_size=64", "extractor.out_size=16",
                                          "model.pose_from_step=0", *(["pnp.in_channels=69"] if (extractor, pnp) == ("gdrnet", "patch") else []),
                                          # untrained decoders disagree everywhere: keep every pixel so the depth is scored
                                          "extractor.depth.drn=off"])
    m = train(cfg)
    (row,) = m["per_condition"]
    assert row["n"] > 0 and 0.0 <= row["add_recall_0.1d"] <= 100.0
    fit_train = m["fit"]["last_train"]
    assert "train/loss_seg" in fit_train and "train/loss_kp" in fit_train
    assert ("train/loss_pose" in fit_train) == (pnp not in ("ransac_epnp", "pvnet_uncertainty"))  # non-differentiable heads: lambda4 = 0
    # the keypoint diagnostics on the validation's GT RoIs, for the extractors with per-cell keypoints
    assert ("val/kp_vs_centre" in m["fit"]["last_val"]) == (extractor in ("dgecn", "segdriven"))
    if extractor == "dgecn":
        assert "train/loss_depth" in fit_train
        assert 0 < m["fit"]["last_val"]["val/depth_abs_rel"] < 10  # the DRN depth against synth's GT depth
        assert 0 < m["fit"]["last_val"]["val/depth_abs_rel_obj"] < 10  # ... on the objects' visible pixels
    else:  # PVNet, SegDriven, GDR-Net: no depth network (PVNet: the vector loss; GDR-Net: xyz, mask, regions)
        assert "train/loss_depth" not in fit_train and ("train/loss_vec" in fit_train) == (extractor == "pvnet")
        assert ("train/loss_xyz" in fit_train) == (extractor == "gdrnet")
    # results.csv scored by dgecn-evaluate-bop's code: the bop19 block of metrics.json (with
    # AR_VSD: synth's test split has depth images)
    from datamodules.evaluate_bop import evaluate_bop_results

    ev = evaluate_bop_results(root, tmp_path / "results.csv")
    assert set(m["bop19"]["mean"]) == {"ar_mssd", "ar_mspd", "ar_vsd", "ar"}
    assert m["bop19"]["mean"] == pytest.approx({k: ev["mean"][k] for k in m["bop19"]["mean"]})
    assert json.loads((tmp_path / "metrics.json").read_text())["bop19"] == m["bop19"]
    # fast_dev_run tested one batch (2 of the 3 images); the evaluator scores every target, the
    # untested image's as failures (BOP's rule for a missing estimate)
    assert row["n"] == 8 and ev["mean"]["n"] == ev["n_targets"] == 12


@pytest.mark.parametrize(("data", "extractor", "pnp"), [("lmo", "dgecn", "dgpnp"), ("lmo", "pvnet", "ransac_epnp"), ("ycbv", "segdriven", "pointnet"),
                                               ("ycbv", "gdrnet", "patch")])
def test_every_extractor_trains_and_tests_through_the_lmo_and_ycbv_configs(tmp_path_factory, tmp_path, data, extractor, pnp):
    """data=lmo / data=ycbv (their holdout validation on train_pbr scenes, their ADD-S sets, the
    LM-O / YCB-V object names, profile=smoke's network) on a BOP folder of images: the tiny synth
    set stands in for the real one. Training, validation and test run from images; the test
    reports the configured objects by name, and the BOP results CSV is written."""
    from .synth_fixture import tiny_synth_root

    root = tiny_synth_root(tmp_path_factory)
    names = {"lmo": {1: "ape", 5: "can"}, "ycbv": {1: "002_master_chef_can", 5: "006_mustard_bottle"}}[data]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"data={data}", f"data.root={root}", "data.obj_ids=[1,5]", "data.symmetric=[5]", "data.val_holdout_scenes=1",
                                          "data.train_splits=[train_pbr]", "profile=smoke", "model=dgecn", f"extractor={extractor}", f"pnp={pnp}",
                                          "logger=csv", "trainer=cpu", f"paths.output_dir={tmp_path}", "callbacks.rich_progress_bar=null",
                                          *(["pnp.in_channels=69"] if pnp == "patch" else []), "extractor.depth.drn=off"])
    assert cfg.extractor.roi_size == 64 and cfg.trainer.limit_train_batches == 2  # profile=smoke sizes the network on every image data set
    m = train(cfg)
    (row,) = m["per_condition"]
    assert set(row["per_object"]) == set(names.values()) and m["symmetric"] == [names[5]]
    assert row["n"] > 0 and 0.0 <= row["add_recall_0.1d"] <= 100.0
    assert "val/add_mean" in m["fit"]["last_val"] and "train/loss_kp" in m["fit"]["last_train"]
    lines = (tmp_path / "results.csv").read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time" and {int(line.split(",")[2]) for line in lines[1:]} <= {1, 5}


def test_multirun_sweep_writes_one_metrics_file_per_job(tmp_path):
    p = run_cli(
        "train.py", "-m", "pnp=ransac_epnp,pointnet", "debug=fdr", *TINY, "data.test_sigmas=[0]",
        f"hydra.sweep.dir={tmp_path}",
    )
    assert p.returncode == 0, p.stderr[-3000:]
    files = sorted(tmp_path.glob("*/metrics.json"))
    assert len(files) == 2
    choices = [json.loads(f.read_text())["choices"]["pnp"] for f in files]
    assert choices == ["ransac_epnp", "pointnet"]
    assert json.loads(files[0].read_text())["per_condition"][0]["add_recall_0.1d"] == 100.0


def test_fig5_sweep_writes_the_table_and_plot(tmp_path):
    p = run_cli(
        "train.py", "-m", "experiment=fig5_sphere", "pnp=oracle,ransac_epnp,dgpnp", "debug=fdr", *TINY,
        f"hydra.sweep.dir={tmp_path}",
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert len(list(tmp_path.glob("*/metrics.json"))) == 3
    rows = (tmp_path / "fig5.csv").read_text().splitlines()
    assert rows[0] == "head,outlier_ratio,sigma,add_mean,add_recall_0.1d,rep_recall_5px,n"
    heads = [r.split(",")[0] for r in rows[1:]]
    assert heads == ["oracle", "oracle", "ransac_epnp", "ransac_epnp", "dgpnp", "dgpnp"]  # 2 sigmas each
    oracle_sigma0 = rows[1].split(",")
    assert oracle_sigma0[2] == "0.0" and float(oracle_sigma0[3]) < 1e-4
    assert (tmp_path / "fig5.png").stat().st_size > 1000
    assert "mean ADD error (mm)" in p.stdout


@pytest.mark.parametrize("debug", ["overfit", "limit"])
def test_debug_configs_compose_and_run(tmp_path, debug):
    cfg = cfg_for("train", tmp_path, ["pnp=pointnet", f"debug={debug}", "trainer.max_epochs=2", "data.test_sigmas=[0]", "pnp.hidden=16"])
    assert cfg.trainer.max_epochs == 2
    train(cfg)
    (row,) = read_metrics(tmp_path)["per_condition"]
    assert row["n"] == 8 and row["add_mean"] > 0


def test_ddp_test_metrics_of_dgecn_equal_a_single_process_run(tmp_path_factory, tmp_path):
    """The composite image module under DDP on 2 CPU processes: the same test metrics as one
    process (each rank tests half of the images; the metric states are gathered)."""
    from .synth_fixture import tiny_synth_root

    root = tiny_synth_root(tmp_path_factory)
    # 6 train_pbr images split 3 / 3 (an even split: DistributedSampler would repeat an image otherwise)
    common = ["model=dgecn", f"data.root={root}", "data.batch_size=1", "data.test_split=train_pbr", "data.targets=null", "train=false",
              "model.test_instances=gt", "extractor/backbone=resnet", "extractor.backbone.width=0.25", "extractor.roi_size=64", "extractor.out_size=16",
              # every RoI cell counts as the object's, so the untrained network still gives (wrong but finite) poses
              "extractor.mask_threshold=0.0", "logger=csv", "callbacks.rich_progress_bar=null"]
    # one thread in every process: Lightning gives each of the 2 DDP ranks one, and a single
    # process with two takes other BLAS/conv paths; the untrained network's top-M cell choice
    # amplifies their ~1e-6 differences into poses 1e-3 rad apart on some CPUs (an AMD EPYC did)
    one_thread = {"OMP_NUM_THREADS": "1"}
    one = run_cli("train.py", *common, "trainer=cpu", f"hydra.run.dir={tmp_path / 'one'}", env=one_thread)
    assert one.returncode == 0, one.stderr[-3000:]
    two = run_cli("train.py", *common, "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.sync_batchnorm=false",
                  f"hydra.run.dir={tmp_path / 'two'}", env=one_thread)
    assert two.returncode == 0, two.stderr[-3000:]
    (a,), (b,) = read_metrics(tmp_path / "one")["per_condition"], read_metrics(tmp_path / "two")["per_condition"]
    assert a["n"] == b["n"] > 0 and a["n_invalid"] == 0 and a["add_mean"] > 0  # finite poses for every instance
    assert b["split"] == a["split"] == "train_pbr"
    # with one thread each the runs agreed to the bit (an AMD EPYC); a median is one instance's
    # error, so where a CPU's float paths still differ it carries them: 0.1 mm / 1e-4 rad
    medians = {"re_median", "te_median", "tz_median"}
    scalars = [k for k in a if k not in ("per_object", "split")]
    assert {k: b[k] for k in scalars if k not in medians} == pytest.approx({k: a[k] for k in scalars if k not in medians}, rel=1e-5)
    assert {k: b[k] for k in medians} == pytest.approx({k: a[k] for k in medians}, abs=1e-4)
    assert b["per_object"].keys() == a["per_object"].keys()
    for obj, row in a["per_object"].items():
        assert {k: v for k, v in b["per_object"][obj].items() if k not in medians} == pytest.approx(
            {k: v for k, v in row.items() if k not in medians}, rel=1e-5), obj
        assert {k: b["per_object"][obj][k] for k in medians} == pytest.approx({k: row[k] for k in medians}, abs=1e-4, nan_ok=True), obj


def test_bad_data_option_names_the_field(tmp_path):
    from hydra.errors import InstantiationException

    with pytest.raises(InstantiationException, match=r"data\.test_outlier_ratio"):
        train(cfg_for("train", tmp_path, ["pnp=ransac_epnp", "data.test_outlier_ratio=2.0"]))


def test_ddp_on_two_cpu_processes_syncs_the_test_metrics(tmp_path):
    p = run_cli(
        "train.py", "trainer=ddp", "trainer.accelerator=cpu", "trainer.devices=2", "trainer.sync_batchnorm=false",
        "pnp=pointnet", "debug=limit", "trainer.max_epochs=1", *[o for o in TINY if not o.startswith("trainer=")],
        "data.test_sigmas=[0]", "pnp.hidden=16", f"hydra.run.dir={tmp_path}",
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.count("run directory:") == 1  # written once, by rank 0
    (row,) = read_metrics(tmp_path)["per_condition"]
    assert row["n"] == 8  # both ranks' halves of the 8 test samples, gathered


def test_resume_training_from_a_checkpoint(tmp_path):
    import torch

    common = ["pnp=pointnet", "pnp.hidden=16", "callbacks.rich_progress_bar=null", "test=false"]
    first = tmp_path / "first"
    train(cfg_for("train", first, [*common, "trainer.max_epochs=1"]))
    last = first / "checkpoints" / "last.ckpt"
    step1 = torch.load(last, weights_only=True)["global_step"]
    second = tmp_path / "second"
    train(cfg_for("train", second, [*common, "trainer.max_epochs=2", f"ckpt_path={last}"]))
    ck = torch.load(second / "checkpoints" / "last.ckpt", weights_only=True)  # plain data
    assert ck["epoch"] == 1 and ck["global_step"] == 2 * step1  # continued, not restarted


@pytest.mark.parametrize("experiment", sorted(p.stem for p in (ROOT / "conf" / "experiment").glob("*.yaml")))
def test_every_experiment_composes(experiment):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={experiment}", "paths.output_dir=unused"])
    assert cfg.task_name == experiment
    assert cfg.data._target_ and cfg.pnp._target_ and cfg.trainer.max_epochs >= 1


def test_kill_minus_9_then_ckpt_path_last_resumes_in_the_same_run_directory(tmp_path):
    """A run killed mid-training is resumed by the same command with ckpt_path=last: it finds
    the run's last.ckpt (refreshed every N steps), continues at its step, in its directory;
    with trainer.deterministic=true it ends with the weights and test metrics of a run that was
    never interrupted (the loader resumes mid-epoch batch for batch, the RNG states come back)."""
    import signal
    import time

    import torch

    args = [*TINY, "pnp=pointnet", "pnp.hidden=16", "data.num_train=256", "data.batch_size=8", "trainer.max_epochs=3", "trainer.deterministic=true",
            "callbacks.step_checkpoint.every_n_train_steps=4", "callbacks.rich_progress_bar=null", f"paths.log_dir={tmp_path}"]
    p = subprocess.run([sys.executable, "train.py", *args, "task_name=uninterrupted"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    (ref_dir,) = (tmp_path / "uninterrupted" / "runs").iterdir()
    cmd = [sys.executable, "train.py", *args, "task_name=resume_test"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    last = None
    while time.time() < deadline and proc.poll() is None:
        found = list((tmp_path / "resume_test" / "runs").glob("*/checkpoints/last.ckpt"))
        if found:
            try:
                if torch.load(found[0], weights_only=True)["global_step"] >= 8:
                    last = found[0]
                    break
            except Exception:  # noqa: BLE001 - the file is being written
                pass
        time.sleep(0.2)
    killed = proc.poll() is None
    if killed:
        proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    run_dir = (last or next((tmp_path / "resume_test" / "runs").glob("*/checkpoints/last.ckpt"))).parent.parent
    step_at_kill = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)["global_step"]
    assert (not killed) or step_at_kill < 3 * 32  # it died before the end
    p = subprocess.run([*cmd, "ckpt_path=last"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    final = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)
    assert final["global_step"] == 3 * 32 and final["epoch"] == 2  # 256 / 8 steps per epoch, 3 epochs
    assert (run_dir / "metrics.json").is_file()  # the resumed run finished in the run directory it came from
    ref = torch.load(ref_dir / "checkpoints" / "last.ckpt", weights_only=True)
    assert ref["state_dict"].keys() == final["state_dict"].keys()
    assert all(torch.equal(ref["state_dict"][k], final["state_dict"][k]) for k in ref["state_dict"]), f"killed at step {step_at_kill}"
    assert read_metrics(run_dir)["per_condition"] == read_metrics(ref_dir)["per_condition"]
    runs = list((tmp_path / "resume_test" / "runs").iterdir())
    assert sum((r / "checkpoints").is_dir() for r in runs) == 1
    # the curve survives: metrics.csv holds the rows before the kill once and those after it, as
    # the uninterrupted run's (wall time aside); metrics.json's best epoch keeps its val row
    def curve(d):
        with open(d / "csv" / "metrics.csv", newline="") as f:
            return [{k: v for k, v in r.items() if k != "val/elapsed_s"} for r in csv.DictReader(f)]
    assert curve(run_dir) == curve(ref_dir), f"killed at step {step_at_kill}"
    with open(run_dir / "csv" / "metrics.csv", newline="") as f:
        clock = [float(r["val/elapsed_s"]) for r in csv.DictReader(f) if r.get("val/elapsed_s")]
    assert len(clock) == 3 and clock == sorted(clock)  # the wall-time clock goes on from the checkpoint's
    best, ref_best = read_metrics(run_dir)["fit"]["best"], read_metrics(ref_dir)["fit"]["best"]
    assert {k: v for k, v in best.items() if k != "checkpoint"} == {k: v for k, v in ref_best.items() if k != "checkpoint"}


def test_ckpt_path_last_without_a_previous_run_names_where_it_looked(tmp_path):
    p = run_cli("train.py", *TINY, "pnp=pointnet", "ckpt_path=last", "task_name=nothing_yet", f"paths.log_dir={tmp_path}")
    assert p.returncode != 0 and "ckpt_path=last: no" in p.stderr and "nothing_yet" in p.stderr


def test_an_unwritable_output_directory_fails_before_training(tmp_path):
    from dgecn.run import check_output_dir

    blocker = tmp_path / "a_file"
    blocker.write_text("")  # a run directory below a file cannot be created, whoever runs the test
    with pytest.raises(PermissionError, match=r"paths.output_dir=.*a_file/run: not writable"):
        check_output_dir(blocker / "run")
    with pytest.raises(OSError, match="MB free"):
        check_output_dir(tmp_path, min_free_mb=1e12)


def test_metrics_json_fit_block_holds_the_best_checkpoints_validation(tmp_path):
    cfg = cfg_for("train", tmp_path, ["pnp=pointnet", "pnp.hidden=16", "trainer.max_epochs=3", "callbacks.rich_progress_bar=null"])
    train(cfg)
    m = read_metrics(tmp_path)
    best = m["fit"]["best"]
    assert best["checkpoint"] == m["best_ckpt"] and best["monitor"] == "val/add_mean"
    assert best["add_mean"] == pytest.approx(best["score"], rel=1e-5)  # the row of the epoch that was tested
    assert best["add_mean"] <= m["fit"]["last_val"]["val/add_mean"] * (1 + 1e-6)  # logged values are float32


def test_the_fit_blocks_best_row_is_the_validation_at_the_checkpoints_step(tmp_path):
    """A run that validates twice an epoch (profile=cpu_long): the best checkpoint's row is the
    validation at its step, not the last validation of its epoch."""
    from types import SimpleNamespace

    import torch

    from dgecn.run import _fit_block

    history = [{"epoch": 0, "step": 192, "add_mean": 0.09}, {"epoch": 0, "step": 384, "add_mean": 0.05},
               {"epoch": 1, "step": 576, "add_mean": 0.035}, {"epoch": 1, "step": 768, "add_mean": 0.036}]
    ckpt = tmp_path / "epoch_001-step_000576.ckpt"
    torch.save({"epoch": 1, "global_step": 576}, ckpt)
    trainer = SimpleNamespace(callback_metrics={"val/add_mean": torch.tensor(0.036)},
                              checkpoint_callback=SimpleNamespace(monitor="val/add_mean", best_model_score=torch.tensor(0.035)))
    best = _fit_block(trainer, SimpleNamespace(val_history=history), str(ckpt))["best"]
    assert best["step"] == 576 and best["add_mean"] == 0.035 == pytest.approx(best["score"])
    assert best["checkpoint"] == str(ckpt) and best["monitor"] == "val/add_mean"
    # a checkpoint of a step no validation row has (a history from before rows had steps): its epoch and step, no figures
    torch.save({"epoch": 1, "global_step": 700}, ckpt)
    assert {k: v for k, v in _fit_block(trainer, SimpleNamespace(val_history=history), str(ckpt))["best"].items()
            if k not in ("checkpoint", "monitor", "score")} == {"epoch": 1, "step": 700}


def test_a_sweep_on_the_submitit_local_launcher_writes_its_table(tmp_path):
    p = run_cli("train.py", "-m", "hydra/launcher=local", *TINY, "pnp=cluster,ransac_epnp", "task_name=local_sweep",
                f"hydra.sweep.dir={tmp_path}", "callbacks.rich_progress_bar=null")
    assert p.returncode == 0, p.stderr[-3000:]
    rows = (tmp_path / "local_sweep.csv").read_text().splitlines()
    assert rows[0].startswith("job,pnp,sigma,outlier_ratio") and len(rows) == 1 + 2 * 2  # 2 jobs x 2 test conditions
    assert any((tmp_path / ".submitit").iterdir())  # the jobs ran through submitit


def test_optuna_sweep_returns_the_optimized_metric(tmp_path):
    p = run_cli("train.py", "-m", "experiment=optuna_pnp", *[o for o in TINY if not o.startswith(("data=", "model=", "extractor="))],
                "hydra.sweeper.n_trials=2", "trainer.max_epochs=1", f"hydra.sweep.dir={tmp_path}", "callbacks.rich_progress_bar=null")
    assert p.returncode == 0, p.stderr[-3000:]
    import yaml

    res = yaml.safe_load((tmp_path / "optimization_results.yaml").read_text())
    assert res["name"] == "optuna" and isinstance(res["best_value"], float) and res["best_value"] > 0
    assert set(res["best_params"]) == {"model.optimizer.lr", "pnp.point_dim", "pnp.emb_dim"}


def test_predict_writes_poses_overlays_and_a_bop_csv_and_reports_bad_images(tmp_path_factory, tmp_path):
    from datamodules import bop_io

    from .synth_fixture import tiny_synth_root

    root = tiny_synth_root(tmp_path_factory)
    run = tmp_path / "run"
    p = run_cli("train.py", f"data.root={root}", "data=synth", "model=dgecn", "extractor=dgecn", "pnp=cluster", "logger=csv", "trainer=cpu",
                "trainer.max_epochs=1", "+trainer.limit_train_batches=2", "+trainer.limit_val_batches=1", "test=false", "data.batch_size=2",
                "extractor/backbone=resnet", "extractor.backbone.width=0.25", "extractor.roi_size=64", "extractor.out_size=16", "callbacks.rich_progress_bar=null",
                f"hydra.run.dir={run}")
    assert p.returncode == 0, p.stderr[-3000:]
    ckpt = run / "checkpoints" / "last.ckpt"
    # a BOP root: cameras from scene_camera.json, ids from the dataset -> a CSV evaluate_bop reads
    out = tmp_path / "pred_bop"
    p = run_cli("predict.py", f"ckpt_path={ckpt}", f"input={root}", f"out={out}", f"hydra.run.dir={tmp_path / 'h1'}")
    assert p.returncode == 0, p.stderr[-3000:]
    n_images = len(list(out.glob("*_overlay.png")))
    assert n_images == len(list(out.glob("*.json"))) > 0
    rows = bop_io.load_bop_results(out / "results.csv")  # parses, in BOP's format
    one = json.loads(next(out.glob("*.json")).read_text())
    assert set(one) >= {"image", "scene_id", "im_id", "poses"} and all(set(q) == {"obj_id", "R", "t", "score"} for q in one["poses"])
    assert len(rows) == sum(len(json.loads(f.read_text())["poses"]) for f in out.glob("*.json"))
    # a folder of images with a camera file, one of them not an image: reported, the others processed
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    src = next((root / "test" / "000000" / "rgb").glob("*.png"))
    (imgs / "a.png").write_bytes(src.read_bytes())
    (imgs / "broken.png").write_bytes(b"not a png")
    (imgs / "cam.json").write_text(json.dumps({"fx": 180.0, "fy": 180.0, "cx": 79.5, "cy": 59.5}))
    p = run_cli("predict.py", f"ckpt_path={ckpt}", f"input={imgs}", f"camera={imgs / 'cam.json'}", f"out={tmp_path / 'pred'}", f"hydra.run.dir={tmp_path / 'h2'}")
    assert p.returncode == 1 and "broken.png: not a readable image" in p.stderr
    assert (tmp_path / "pred" / "a.json").is_file() and (tmp_path / "pred" / "a_overlay.png").is_file()
    # no camera for plain images; a checkpoint of a PnP stage
    p = run_cli("predict.py", f"ckpt_path={ckpt}", f"input={imgs}", f"hydra.run.dir={tmp_path / 'h3'}")
    assert p.returncode != 0 and "pass camera=K.json" in p.stderr


@pytest.mark.parametrize("data", ["synth", "lmo", "ycbv", "sphere", "sphere_ss"])
@pytest.mark.parametrize("profile", ["cpu", "paper", "cpu_long"])
def test_profiles_size_each_data_set(profile, data):
    """profile=cpu|paper|cpu_long picks conf/sizing/<profile>_<data>.yaml: the network's sizes on
    images, the sample counts and schedules on the sphere."""
    image = data in ("synth", "lmo", "ycbv")
    parts = [] if image else ["model=pnp_stage", "extractor=simulated"]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"data={data}", *parts, f"profile={profile}", "paths.output_dir=unused"])
        base = compose("train", overrides=[f"data={data}", *parts, "paths.output_dir=unused"])
    if image:
        bb = cfg.extractor.backbone
        if profile == "paper":  # the paper's ResNet-50 at full width, GDR-Net's 256-px RoIs on a 64 x 64 grid
            assert (bb.depth, bb.width, cfg.extractor.roi_size, cfg.extractor.out_size) == (50, 1.0, 256, 64)
            assert cfg.extractor.roi_features == "crop" and base.extractor.roi_features == "align"  # the paper's zoom-in crops; RoIAlign on CPU
            assert (cfg.extractor.keypoint_head, cfg.extractor.symmetry_aware) == ("offset", False)  # the paper's head and targets
            assert (base.extractor.keypoint_head, base.extractor.symmetry_aware) == ("heatmap", True)  # the 30-min default's
            assert cfg.trainer.max_epochs == (200 if data == "synth" else 40) and cfg.trainer.accelerator == "gpu"
        elif profile == "cpu_long":
            assert bb.name == "efficientnet_lite0" and "depth" not in bb  # the default's backbone
            if data == "synth":  # ... with the zoom-in crops and the confidence target exp(-error) it was measured with, the default's heatmap head
                assert OmegaConf.to_container(cfg.extractor, resolve=True) == {**OmegaConf.to_container(base.extractor, resolve=True), "roi_features": "crop",
                                                                               "conf_scale": 1.0}
                assert (cfg.extractor.keypoint_head, cfg.extractor.symmetry_aware, cfg.pnp.refine) == ("heatmap", True, "gn")
                assert (cfg.data.synth.scenes, cfg.trainer.max_epochs, cfg.trainer.val_check_interval) == (384, 3, 0.5)  # distinct views over repeats (README)
            else:  # no cpu_long sizing for the BOP datasets yet
                assert cfg == base
        elif data == "synth":  # Table 1's first stage on synth: 12 epochs, L_p from step 60, on the 16 version-1 scenes it was measured on
            assert (cfg.trainer.max_epochs, cfg.model.pose_from_step) == (12, 60)
            assert (cfg.data.synth.scenes, cfg.data.synth.version) == (16, 1) and (base.data.synth.scenes, base.data.synth.version) == (96, 2)
            assert OmegaConf.to_container(cfg.extractor, resolve=True) == {**OmegaConf.to_container(base.extractor, resolve=True), "roi_features": "crop",
                                                                           "conf_scale": 1.0, "keypoint_head": "offset", "symmetry_aware": False}
            # the tables were measured with zoom-in crops, exp(-error), the offset votes and the annotated poses' targets
        else:  # the defaults are the CPU sizes
            assert cfg == base
    elif profile == "cpu_long":  # no cpu_long sizing for the sphere: the defaults
        assert cfg == base
    else:
        assert (cfg.data.num_train, cfg.trainer.max_epochs) == ((16000, 2) if profile == "cpu" else (20000, 200))


@pytest.mark.parametrize("experiment, epochs", [("table1", 4), ("table4", 8), ("table1_extractors", 12)])
def test_an_experiment_has_its_own_sizes_per_profile_and_data(experiment, epochs):
    """conf/experiment_sizing/<experiment>_<profile>_<data>.yaml follows the experiment: Table 1's
    cells (4 epochs) and Table 4's (8) at profile=cpu on synth; Table 1's first stage keeps the
    profile's 12; a profile without one (smoke) keeps its own."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cpu = compose("train", overrides=[f"experiment={experiment}", "profile=cpu", "paths.output_dir=unused"])
        smoke = compose("train", overrides=[f"experiment={experiment}", "profile=smoke", "paths.output_dir=unused"])
    assert cpu.trainer.max_epochs == epochs and smoke.trainer.max_epochs == 1
