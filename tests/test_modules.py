"""The shared base of the pose modules: NaN steps, BOP results, metrics.json."""

import json
import time

import lightning as L
import pytest
import torch

from datamodules.sphere import SphereDataModule
from datamodules.evaluate_bop import evaluate_bop_results
from dgecn.modules import PnPStage, pose_targets
from dgecn.modules.base import parts_differences
from dgecn.pnp import PointNetPnP

from .conftest import ROOT
from .synth_fixture import tiny_synth_root


def test_parts_differences_names_each_changed_or_missing_key_sorted_and_filters_by_prefix():
    saved = {"model": "DGECN", "extractor": "DGECNExtractor", "extractor.roi_features": "crop", "head": "DGPnP"}
    built = {"model": "DGECN", "extractor": "DGECNExtractor", "extractor.roi_features": "align", "head": "PatchPnP", "head.groups": "9"}
    assert parts_differences(saved, built) == ["extractor.roi_features: checkpoint crop vs config align",
                                               "head: checkpoint DGPnP vs config PatchPnP",
                                               "head.groups: checkpoint default vs config 9"]
    assert parts_differences(saved, built, prefix="head.") == ["head.groups: checkpoint default vs config 9"]
    assert parts_differences(saved, dict(saved)) == []


class NaNEvery(PnPStage):
    """A PnP stage whose loss is NaN on the steps in ``bad`` (``None``: every step)."""

    def __init__(self, bad: set[int] | None, **kw) -> None:
        super().__init__(**kw)
        self.bad = bad

    def training_losses(self, batch):
        terms = super().training_losses(batch)
        if self.bad is None or self.global_step in self.bad:
            terms["loss"] = terms["loss"] * float("nan")
        return terms


def _fit(model, tmp_path, steps: int):
    dm = SphereDataModule(num_train=32, num_val=8, num_test=8, batch_size=4, test_sigmas=[0], test_outlier_ratio=0.1, num_hypotheses=20)
    ckpt = L.pytorch.callbacks.ModelCheckpoint(dirpath=tmp_path, save_last=True)
    trainer = L.Trainer(max_steps=steps, logger=False, enable_progress_bar=False, enable_model_summary=False, callbacks=[ckpt],
                        limit_val_batches=1, accelerator="cpu")
    trainer.fit(model, datamodule=dm)
    return trainer


def test_a_nan_step_is_skipped_counted_and_never_saved(tmp_path):
    torch.manual_seed(0)
    objects = SphereDataModule(num_train=1).objects
    model = NaNEvery({1, 3}, head=PointNetPnP(hidden=16, fc=(32,)), objects=objects, optimizer=lambda params: torch.optim.Adam(params, 1e-3))
    trainer = _fit(model, tmp_path, steps=6)
    assert model.skipped_steps == 2
    assert trainer.callback_metrics["train/skipped_steps"] == 2
    state = torch.load(tmp_path / "last.ckpt", weights_only=True)["state_dict"]
    assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())


def test_a_skipped_step_leaves_the_weights_alone(tmp_path):
    torch.manual_seed(0)
    objects = SphereDataModule(num_train=1).objects
    model = NaNEvery(None, head=PointNetPnP(hidden=16, fc=(32,)), objects=objects, optimizer=lambda params: torch.optim.Adam(params, 1e-3),
                     max_skipped_steps=10)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    _fit(model, tmp_path, steps=3)
    assert model.skipped_steps == 3
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


def test_a_run_of_nan_steps_stops_with_a_clear_error(tmp_path):
    objects = SphereDataModule(num_train=1).objects
    model = NaNEvery(None, head=PointNetPnP(hidden=16, fc=(32,)), objects=objects, optimizer=lambda params: torch.optim.Adam(params, 1e-3),
                     max_skipped_steps=3)
    with pytest.raises(FloatingPointError, match="non-finite 3 steps in a row.*loss"):
        _fit(model, tmp_path, steps=6)


class NaNGradient(PnPStage):
    """A PnP stage whose loss is finite but whose gradient is NaN on the steps in ``bad``."""

    def __init__(self, bad, **kw):
        super().__init__(**kw)
        self.bad, self.calls = bad, 0

    def training_losses(self, batch):
        terms = super().training_losses(batch)
        if self.bad is None or self.calls in self.bad:
            terms["loss"] = terms["loss"] * 1.0
            terms["loss"].register_hook(lambda g: g * float("nan"))  # NaN in the backward only: the loss stays finite
        self.calls += 1
        return terms


def test_a_nan_gradient_with_a_finite_loss_skips_the_step(tmp_path):
    torch.manual_seed(0)
    objects = SphereDataModule(num_train=1).objects
    model = NaNGradient({1}, head=PointNetPnP(hidden=16, fc=(32,)), objects=objects, optimizer=lambda params: torch.optim.Adam(params, 1e-3))
    _fit(model, tmp_path, steps=4)
    assert model.skipped_steps == 1
    state = torch.load(tmp_path / "last.ckpt", weights_only=True)["state_dict"]
    assert all(torch.isfinite(v).all() for v in state.values() if v.is_floating_point())
    always = NaNGradient(None, head=PointNetPnP(hidden=16, fc=(32,)), objects=objects, optimizer=lambda params: torch.optim.Adam(params, 1e-3),
                         max_skipped_steps=3)
    with pytest.raises(FloatingPointError, match="gradient was non-finite 3 steps in a row"):
        _fit(always, tmp_path / "b", steps=6)


def test_pose_targets_reads_both_batch_layouts():
    dm = SphereDataModule(num_train=4, batch_size=4, num_hypotheses=10)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    t = pose_targets(batch)
    assert t.R.shape == (4, 3, 3) and t.scene_id is None and torch.equal(t.obj_id, batch["corr"].obj_id)
    with pytest.raises(KeyError, match="'inst'.*'corr'"):
        pose_targets({"rgb": None})


def test_the_results_csv_scores_like_metrics_json(tmp_path_factory, tmp_path):
    """A synth test run writes results.csv; the BOP evaluator on it gives metrics.json's numbers."""
    from hydra import compose, initialize_config_dir

    from dgecn.run import train

    root = tiny_synth_root(tmp_path_factory)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"data.root={root}", "data=synth", "model=pnp_stage", "extractor=simulated", "pnp=ransac_epnp", "logger=csv", "trainer=cpu",
                                          f"paths.output_dir={tmp_path}", "data.batch_size=2"])
    m = train(cfg)
    (row,) = m["per_condition"]
    csv = tmp_path / "results.csv"
    assert csv.is_file()
    ev = evaluate_bop_results(root, csv, "synth")
    assert ev["mean"]["n"] == row["n"] == json.loads((tmp_path / "metrics.json").read_text())["per_condition"][0]["n"]
    for k in ("add_recall_0.1d", "rep_recall_5px"):
        key = {"add_recall_0.1d": "ad_0.1d", "rep_recall_5px": "rep_5px"}[k]
        assert ev["mean"][key] == pytest.approx(row[k], abs=1e-9), k
    assert set(row["per_object"]) == {ev["names"][o] for o in ev["per_object"]}


def test_checkpoints_hold_plain_hyperparameters(tmp_path):
    """Config containers passed as arguments (lambdas, init_from, freeze) are saved as plain
    dicts/lists, so a checkpoint loads with weights_only=True."""
    from omegaconf import OmegaConf

    objects = SphereDataModule(num_train=1).objects
    model = PnPStage(head=PointNetPnP(hidden=16, fc=(32,)), objects=objects, optimizer=lambda params: torch.optim.Adam(params, 1e-3),
                     init_from=OmegaConf.create({"head": None}), freeze=OmegaConf.create([]))
    assert type(model.hparams["init_from"]) is dict and type(model.hparams["freeze"]) is list
    _fit(model, tmp_path, steps=1)
    ck = torch.load(tmp_path / "last.ckpt", weights_only=True)
    assert ck["dgecn_parts"] == {"model": "PnPStage", "head": "PointNetPnP"}


def test_a_resumed_fit_keeps_the_val_history_and_the_wall_clock_and_a_test_does_not_touch_them(tmp_path):
    torch.manual_seed(0)
    objects = SphereDataModule(num_train=1).objects
    build = lambda: PnPStage(head=PointNetPnP(hidden=16, fc=(32,)), objects=objects, optimizer=lambda params: torch.optim.Adam(params, 1e-3))  # noqa: E731
    first = build()
    _fit(first, tmp_path, steps=16)  # 2 epochs of 8 steps
    saved = torch.load(tmp_path / "last.ckpt", weights_only=True)["dgecn_fit"]
    assert [r["epoch"] for r in saved["val_history"]] == [0, 1] and saved["elapsed_s"] > 0

    resumed = build()
    dm = SphereDataModule(num_train=32, num_val=8, num_test=8, batch_size=4, test_sigmas=[0], test_outlier_ratio=0.1, num_hypotheses=20)
    trainer = L.Trainer(max_steps=24, logger=False, enable_progress_bar=False, enable_model_summary=False, limit_val_batches=1,
                        accelerator="cpu", enable_checkpointing=False)
    trainer.fit(resumed, datamodule=dm, ckpt_path=tmp_path / "last.ckpt")
    assert [r["epoch"] for r in resumed.val_history] == [0, 1, 2]
    assert resumed.val_history[:2] == saved["val_history"]
    assert resumed._elapsed_before == saved["elapsed_s"]
    assert time.perf_counter() - resumed._fit_start > saved["elapsed_s"]  # the clock went on from the checkpoint's

    tested = build()
    L.Trainer(logger=False, enable_progress_bar=False, enable_model_summary=False, accelerator="cpu").test(tested, datamodule=dm, ckpt_path=tmp_path / "last.ckpt")
    assert tested.val_history == [] and tested._elapsed_before == 0.0  # testing a checkpoint is not resuming it
