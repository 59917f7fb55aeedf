import csv
import json

import pytest

from callbacks.learning_curves import curve_rows, find_runs, main, read_scalars, run_label


def fake_run(root, name, val_steps, choices=None):
    """A run directory as train.py leaves it: tensorboard/ events (train loss every 2 steps,
    val/* at ``val_steps``) and optionally a metrics.json with its choices."""
    from torch.utils.tensorboard import SummaryWriter

    d = root / name
    w = SummaryWriter(str(d / "tensorboard"))
    for s in range(0, max(val_steps) + 1, 2):
        w.add_scalar("train/loss", 10.0 / (1 + s), s)
        w.add_scalar("train/loss_kp", 5.0 / (1 + s), s)
    for i, s in enumerate(val_steps):
        w.add_scalar("val/add_mean", 0.5 / (1 + i), s)
        w.add_scalar("val/add_recall_0.1d", 10.0 * i, s)
        w.add_scalar("val/elapsed_s", 60.0 * (i + 1), s)
    w.close()
    if choices:
        (d / "metrics.json").write_text(json.dumps({"choices": choices}))
    return d


def test_curve_rows_pair_each_validation_with_its_wall_time_and_the_last_training_loss(tmp_path):
    d = fake_run(tmp_path, "a", [5, 11])
    sc = read_scalars(d)
    rows = curve_rows(sc, "a")
    assert [r["step"] for r in rows] == [5, 11]
    assert [r["elapsed_s"] for r in rows] == [60.0, 120.0]
    assert rows[1]["val/add_mean"] == pytest.approx(0.25) and rows[1]["val/add_recall_0.1d"] == pytest.approx(10.0)
    # the training loss logged last at or before the validation step: step 4 for 5, step 10 for 11
    assert rows[0]["train/loss"] == pytest.approx(10.0 / 5) and rows[1]["train/loss_kp"] == pytest.approx(5.0 / 11)


def test_the_command_line_writes_one_csv_for_a_sweep_labelled_by_its_choices(tmp_path):
    fake_run(tmp_path / "sweep", "0", [3, 7], choices={"extractor": "pvnet", "pnp": "dgpnp"})
    fake_run(tmp_path / "sweep", "1", [3], choices={"extractor": "gdrnet", "pnp": "patch"})
    assert run_label(tmp_path / "sweep" / "1") == "gdrnet/patch"
    main([str(tmp_path / "sweep"), "--out", str(tmp_path / "out" / "curves")])
    rows = list(csv.DictReader((tmp_path / "out" / "curves.csv").open()))
    assert [(r["run"], r["step"]) for r in rows] == [("pvnet/dgpnp", "3"), ("pvnet/dgpnp", "7"), ("gdrnet/patch", "3")]
    assert float(rows[1]["val/add_mean"]) == pytest.approx(0.25)
    assert (tmp_path / "out" / "curves.png").stat().st_size > 1000


def test_a_directory_without_runs_or_events_is_named(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty: no run directory"):
        find_runs([tmp_path / "empty"])
    with pytest.raises(FileNotFoundError, match="no TensorBoard event file"):
        read_scalars(tmp_path / "empty")


def test_a_sweeps_curves_table_skips_test_only_jobs_and_names_a_sweep_without_events(tmp_path):
    from callbacks.sweep_tables import write_tables

    sweep = tmp_path / "sweep"
    fake_run(sweep, "0", [3, 7], choices={"extractor": "dgecn", "pnp": "dgpnp"})
    (sweep / "1").mkdir()  # a test-only job: metrics.json, no events
    (sweep / "1" / "metrics.json").write_text(json.dumps({"choices": {"extractor": "pvnet", "pnp": "ransac_epnp"}, "per_condition": []}))
    (sweep / "0" / "metrics.json").write_text(json.dumps({"choices": {"extractor": "dgecn", "pnp": "dgpnp"}, "per_condition": []}))
    paths = write_tables(sweep, ["curves"])
    assert [p.name for p in paths] == ["curves.csv", "curves.png"]
    assert {r["run"] for r in csv.DictReader((sweep / "curves.csv").open())} == {"dgecn/dgpnp"}
    (tmp_path / "bare" / "0").mkdir(parents=True)
    (tmp_path / "bare" / "0" / "metrics.json").write_text("{}")
    with pytest.raises(ValueError, match="no job logged TensorBoard events"):
        write_tables(tmp_path / "bare", ["curves"])
