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


# ------------------------------------------------------------------ the paper's Tables 1 and 4
def table_job(root, num, extractor, pnp, per_object, data="synth", choices=None, overrides=(), auc=None, extra=None):
    d = root / str(num)
    d.mkdir(parents=True)
    mean = sum(per_object.values()) / len(per_object)
    row = {"split": "test", "add_recall_0.1d": mean, "auc_adds": auc, "n": 10, "per_object": {o: {"ad_0.1d": v} for o, v in per_object.items()},
           **(extra or {})}
    payload = {"choices": {"extractor": extractor, "pnp": pnp, "data": data, **(choices or {})}, "overrides": list(overrides),
               "per_condition": [row], "symmetric": ["brick"]}
    (d / "metrics.json").write_text(json.dumps(payload))


def test_table1_is_written_in_the_papers_layout(tmp_path):
    # written out of order: the table orders extractors and heads as the paper does
    table_job(tmp_path, 0, "pvnet", "bpnp", {"drill": 10.0, "brick": 20.0})
    table_job(tmp_path, 1, "dgecn", "ransac_epnp", {"drill": 30.0, "brick": 40.0})
    table_job(tmp_path, 2, "dgecn", "dgpnp", {"drill": 50.0, "brick": 70.0}, auc=81.25,
              extra={"rep_recall_5px": 12.5, "ar": 33.0, "add_mean": 0.0784, "n_invalid": 3})
    paths = write_tables(tmp_path, ["table1"])
    assert sorted(p.name for p in paths) == ["table1.csv", "table1.md", "table1.tex", "table1_summary.csv"]
    md = (tmp_path / "table1.md").read_text().splitlines()
    assert md[2] == "| 2D-3D extractor | PnP type | drill | brick (s) | Mean |"
    assert md[4] == "| DGECN | DG-PnP | 50.0 | 70.0 | 60.0 |"
    assert md[5] == "|  | RANSAC-based PnP | 30.0 | 40.0 | 35.0 |" and md[6] == "| PVNet | BPnP | 10.0 | 20.0 | 15.0 |"
    assert "paper" not in "\n".join(md)  # not LM-O: no reference block
    # the second block: each cell's mean recalls, its mean ADD in mm, and the instances with no pose
    i = md.index("| 2D-3D extractor | PnP type | ADD(-S)@0.1d | AUC of ADD-S | REP@5px | AR (MSSD, MSPD) | mean ADD (mm) | no pose / n |")
    assert md[i + 2] == "| DGECN | DG-PnP | 60.0 | 81.2 | 12.5 | 33.0 | 78 | 3 / 10 |"
    assert md[i + 4] == "| PVNet | BPnP | 15.0 | – | – | – | – | 0 / 10 |"
    summary = list(csv.DictReader((tmp_path / "table1_summary.csv").open()))
    assert summary[0]["auc_adds"] == "81.25" and summary[0]["add_mean"] == "0.0784" and summary[2]["auc_adds"] == ""
    rows = list(csv.DictReader((tmp_path / "table1.csv").open()))
    assert [(r["extractor"], r["pnp"], r["mean"]) for r in rows] == [("dgecn", "dgpnp", "60.0"), ("dgecn", "ransac_epnp", "35.0"), ("pvnet", "bpnp", "15.0")]
    tex = (tmp_path / "table1.tex").read_text()
    assert tex.startswith("\\begin{tabular}{|c|c|c|c|c|}") and "DGECN & DG-PnP & 50.0 & 70.0 & 60.0 \\\\" in tex


def test_table1_on_lmo_adds_the_papers_numbers_and_table4_reads_the_depth_cells(tmp_path):
    t1 = tmp_path / "t1"
    table_job(t1, 0, "dgecn", "dgpnp", {"ape": 1.0, "eggbox": 2.0}, data="lmo")
    write_tables(t1, ["table1"])
    md = (t1 / "table1.md").read_text()
    assert "The paper's Table 1 (LM-O)" in md and "| DGECN | DG-PnP | 54.3 | 75.9 | 22.4 | 77.5 | 51.2 | 57.8 | 66.9 | 63.2 | 58.7 |" in md
    assert "eggbox (s) | glue (s)" in md
    t4 = tmp_path / "t4"
    for i, (cell, add) in enumerate([("none", 10.0), ("both", 40.0), ("pnp_only", 20.0), ("extractor_only", 30.0)]):
        table_job(t4, i, "dgecn", "dgpnp", {"drill": add}, choices={"depth_ablation": cell}, auc=add + 50)
    write_tables(t4, ["table4"])
    lines = (t4 / "table4.md").read_text().splitlines()
    assert lines[4:8] == ["| w/ | w/ | 40.0 | 90.0 |", "| w/ | w/o | 30.0 | 80.0 |", "| w/o | w/ | 20.0 | 70.0 |", "| w/o | w/o | 10.0 | 60.0 |"]
    with pytest.raises(ValueError, match="no choices.extractor"):
        bad = tmp_path / "bad"
        (bad / "0").mkdir(parents=True)
        (bad / "0" / "metrics.json").write_text(json.dumps({"per_condition": [{}]}))
        write_tables(bad, ["table1"])


def test_profile_smoke_runs_every_table1_cell_and_writes_the_table(tmp_path):
    """experiment=table1_extractors then experiment=table1, profile=smoke: the four extractors
    trained once at their keyed paths, then 4 extractors x 5 heads, 20 filled cells."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    # the smoke synth data is rendered under tmp_path too: nothing is left in the checkout's data/
    common = ["profile=smoke", f"paths.log_dir={tmp_path}", f"paths.data_dir={tmp_path / 'data'}", "callbacks.rich_progress_bar=null", "logger=csv"]
    sweep = tmp_path / "sweep"
    # without the first stage a row names the checkpoint it needs
    p = subprocess.run([sys.executable, "train.py", "-m", "experiment=table1", "table1_row=pvnet", "pnp=dgpnp", *common, f"hydra.sweep.dir={sweep}"],
                       cwd=root, capture_output=True, text=True, timeout=900)
    assert p.returncode != 0 and "table1_extractors/synth-smoke-resnet-s42/pvnet/checkpoints/last.ckpt: no such file" in p.stderr
    p = subprocess.run([sys.executable, "train.py", "-m", "experiment=table1_extractors", *common], cwd=root, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert {c.parent.parent.name for c in (tmp_path / "table1_extractors" / "synth-smoke-resnet-s42").glob("*/checkpoints/last.ckpt")} == {"dgecn", "pvnet", "segdriven", "gdrnet"}
    p = subprocess.run([sys.executable, "train.py", "-m", "experiment=table1", *common, f"hydra.sweep.dir={sweep}"], cwd=root, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    tmp_path = sweep
    rows = list(csv.DictReader((tmp_path / "table1.csv").open()))
    assert len(rows) == 20 and {(r["extractor"], r["pnp"]) for r in rows} == {
        (e, h) for e in ("dgecn", "pvnet", "segdriven", "gdrnet") for h in ("dgpnp", "pointnet", "patch", "ransac_epnp", "bpnp")}
    assert all(r["mean"] != "" and 0.0 <= float(r["mean"]) <= 100.0 for r in rows)
    assert (tmp_path / "table1.tex").is_file() and (tmp_path / "table1_jobs.md").is_file()
