import csv
import json

import pytest

from callbacks.sweep_tables import SweepTableWriter, collect_runs, fig5_rows, write_tables


def fake_job(root, num, head, add_by_sigma, ratio=0.3, overrides=()):
    d = root / str(num)
    d.mkdir(parents=True)
    rows = [
        {"sigma": s, "outlier_ratio": ratio, "add_mean": a, "add_recall_0.1d": 50.0, "rep_recall_5px": 40.0, "n": 10, "n_invalid": 0}
        for s, a in add_by_sigma.items()
    ]
    payload = {"task_name": "fig5_sphere", "choices": {"pnp": head}, "overrides": list(overrides), "per_condition": rows}
    (d / "metrics.json").write_text(json.dumps(payload))


def test_fig5_rows_order_heads_and_keep_every_condition(tmp_path):
    fake_job(tmp_path, 0, "dgpnp", {0.0: 0.05, 9.0: 0.02})
    fake_job(tmp_path, 1, "ransac_epnp", {0.0: 0.0, 9.0: 0.03})
    fake_job(tmp_path, 2, "dgpnp", {0.0: 0.04, 9.0: 0.01})  # a second dgpnp job is kept apart
    fake_job(tmp_path, 3, "dgpnp", {0.0: 0.2, 9.0: 0.3}, overrides=["pnp=dgpnp", "pnp.use_depth=false", "data.num_test=5"])
    rows = fig5_rows(collect_runs(tmp_path))
    assert [r["head"] for r in rows] == ["ransac_epnp"] * 2 + ["dgpnp"] * 2 + ["dgpnp#2"] * 2 + ["dgpnp[use_depth=false]"] * 2
    assert [r["sigma"] for r in rows[:2]] == [0.0, 9.0]
    assert rows[2]["add_mean"] == 0.05 and rows[5]["add_mean"] == 0.01 and rows[-1]["add_mean"] == 0.3


def test_write_tables_writes_csv_markdown_and_plot(tmp_path):
    fake_job(tmp_path, 0, "ransac_epnp", {0.0: 0.0, 15.0: 0.03}, ratio=0.1)
    fake_job(tmp_path, 1, "ransac_epnp", {0.0: 0.001, 15.0: 0.04}, ratio=0.3)
    paths = write_tables(tmp_path, ["fig5"])
    assert {p.name for p in paths} == {"fig5.csv", "fig5.md", "fig5.png"}
    with (tmp_path / "fig5.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["head", "outlier_ratio", "sigma", "add_mean", "add_recall_0.1d", "rep_recall_5px", "n"]
    assert len(rows) == 4 and float(rows[1]["add_mean"]) == 0.03
    md = (tmp_path / "fig5.md").read_text()
    assert "| RANSAC-EPnP | 0.0 | 30.0 |" in md and "10% outliers" in md and "30% outliers" in md
    assert (tmp_path / "fig5.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_sweeps_raise_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        collect_runs(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="no metrics.json"):
        collect_runs(tmp_path)
    (tmp_path / "0").mkdir()
    (tmp_path / "0" / "metrics.json").write_text("{oops")
    with pytest.raises(ValueError, match="0/metrics.json: not valid JSON"):
        collect_runs(tmp_path)
    (tmp_path / "0" / "metrics.json").write_text(json.dumps({"per_condition": []}))
    with pytest.raises(ValueError, match="choices.pnp"):
        fig5_rows(collect_runs(tmp_path))
    with pytest.raises(ValueError, match="unknown table"):
        SweepTableWriter(tables=["table9"])


def test_any_sweep_gets_a_table_named_after_it(tmp_path):
    fake_job(tmp_path, 0, "dgpnp", {9.0: 0.016}, overrides=["pnp.rot6d=rows", "seed=1"])
    fake_job(tmp_path, 1, "dgpnp", {9.0: 0.021}, overrides=["pnp.rot6d=cols", "seed=1"])
    paths = write_tables(tmp_path, ["sweep"], name="my_sweep")
    assert {p.name for p in paths} == {"my_sweep.csv", "my_sweep.md"}
    rows = list(csv.DictReader(open(tmp_path / "my_sweep.csv")))
    assert [r["pnp.rot6d"] for r in rows] == ["rows", "cols"] and "seed" not in rows[0]  # only what was swept
    md = (tmp_path / "my_sweep.md").read_text()
    assert "16.0 mm" in md and "21.0 mm" in md and "%" in md


def test_every_multirun_has_the_sweep_table_callback():
    from hydra import compose, initialize_config_dir

    from .conftest import ROOT

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["experiment=sphere"], return_hydra_config=True)
    cb = cfg.hydra.callbacks.sweep_table
    assert cb._target_ == "callbacks.sweep_tables.SweepTableWriter" and list(cb.tables) == ["sweep"] and cb.name == "sphere"
