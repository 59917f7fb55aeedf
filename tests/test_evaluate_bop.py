import json

import numpy as np
import pytest

from datamodules import bop_io
from datamodules.evaluate_bop import evaluate_bop_results, main

from .bop_fixture import make_tiny_bop, rot_z


def write_results(path, gt):
    rows = [
        # image 0: object 1 exact; a lower-scored second estimate that must be ignored (inst_count 1)
        bop_io.BOPResult(2, 0, 1, 0.9, gt[0][0]["R"], gt[0][0]["t"]),
        bop_io.BOPResult(2, 0, 1, 0.1, np.eye(3), gt[0][0]["t"] + 0.5),
        # image 0: object 10 (symmetric cylinder) rotated about its axis: correct under ADD-S
        bop_io.BOPResult(2, 0, 10, 0.8, gt[0][1]["R"] @ rot_z(1.2), gt[0][1]["t"]),
        # image 1: object 1 off by 5 cm (fails at 0.1 d, d ~ 0.1 m); object 10 has no estimate
        bop_io.BOPResult(2, 1, 1, 0.7, gt[1][0]["R"], gt[1][0]["t"] + np.array([0.05, 0, 0])),
        # an estimate of an object that is not a target in that image is ignored
        bop_io.BOPResult(2, 1, 5, 0.7, np.eye(3), np.array([0, 0, 1.0])),
    ]
    bop_io.save_bop_results(path, rows)


def test_evaluate_bop_matching_symmetry_and_missing(tmp_path):
    meta = make_tiny_bop(tmp_path)
    write_results(tmp_path / "res.csv", meta["gt"])
    out = evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo")
    o1, o10 = out["per_object"]["1"], out["per_object"]["10"]
    assert o1["n"] == 2 and o10["n"] == 2
    assert o1["ad_0.1d"] == pytest.approx(50.0)
    assert o10["ad_0.1d"] == pytest.approx(50.0)  # one correct under ADD-S, one missing
    assert o10["rep_5px"] == pytest.approx(50.0)  # symmetric REP forgives the rotation
    assert out["mean"]["ad_0.1d"] == pytest.approx(50.0)
    assert out["symmetric"] == [10]


def test_evaluate_bop_bop19_average_recalls(tmp_path):
    meta = make_tiny_bop(tmp_path)
    write_results(tmp_path / "res.csv", meta["gt"])
    out = evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo")
    o1, o10 = out["per_object"]["1"], out["per_object"]["10"]
    # object 1: exact in image 0 (every threshold); 5 cm off at z = 0.7 m in image 1: MSSD
    # 0.05 m > 0.5 d fails every MSSD threshold, MSPD 600 x 0.05 / 0.7 = 42.9 px passes 45 and 50
    assert o1["ar_mssd"] == pytest.approx(50.0) and o1["ar_mspd"] == pytest.approx(60.0)
    assert o1["ar"] == pytest.approx(55.0)
    # object 10: rotated about its continuous symmetry axis (correct), and one missing
    assert o10["ar_mssd"] == pytest.approx(50.0) and o10["ar_mspd"] == pytest.approx(50.0)
    # the dataset score pools the four targets
    assert out["mean"]["ar_mssd"] == pytest.approx(50.0) and out["mean"]["ar_mspd"] == pytest.approx(55.0)


def test_evaluate_bop_cli_writes_metrics_and_table(tmp_path, capsys):
    meta = make_tiny_bop(tmp_path)
    write_results(tmp_path / "res.csv", meta["gt"])
    assert main(["--root", str(tmp_path), "--results", str(tmp_path / "res.csv"), "--dataset", "lmo", "--out", str(tmp_path / "ev")]) == 0
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert set(metrics) == {"per_object", "mean", "warnings"}
    assert set(metrics["mean"]) == {"ad_0.02d", "ad_0.05d", "ad_0.1d", "rep_5px", "auc_adds", "auc_ad", "n", "ar_mssd", "ar_mspd", "ar", "re_median", "te_median", "tz_median",
                                "ad_0.1d_rot", "ad_0.1d_trans"}
    table = (tmp_path / "ev" / "table.md").read_text()
    assert table.splitlines()[0] == "| Metric | ape | eggbox (s) | Mean |"
    assert "| ADD(-S) 0.1d | 50.0 | 50.0 | 50.0 |" in table
    # object 1: one exact estimate, one 5 cm off -> median 2.5 cm; the eggbox's turn about its
    # axis is no rotation error (up to the sampling of its continuous symmetry)
    assert metrics["per_object"]["1"]["te_median"] == pytest.approx(0.025) and metrics["per_object"]["10"]["re_median"] == pytest.approx(0.0, abs=0.01)
    assert "| median translation error (mm) | 25.0 |" in table and "| median rotation error (deg) | 0.0 |" in table
    # each half alone: object 1's 5 cm is all translation (its rotation alone passes twice); the
    # eggbox's missing estimate fails both halves
    assert "| ADD(-S) 0.1d, rotation alone (GT t) | 100.0 | 50.0 | 75.0 |" in table
    assert "| ADD(-S) 0.1d, translation alone (GT R) | 50.0 | 50.0 | 50.0 |" in table
    assert "eggbox (s)" in capsys.readouterr().out


def test_evaluate_bop_keyframe_list(tmp_path):
    meta = make_tiny_bop(tmp_path)
    write_results(tmp_path / "res.csv", meta["gt"])
    (tmp_path / "keyframe.txt").write_text("0002/000000\n")
    out = evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo", targets=tmp_path / "keyframe.txt")
    assert out["per_object"]["1"]["ad_0.1d"] == pytest.approx(100.0)
    assert out["per_object"]["10"]["n"] == 1


def test_evaluate_bop_clear_errors(tmp_path, capsys):
    make_tiny_bop(tmp_path)
    bop_io.save_bop_results(tmp_path / "res.csv", [])
    assert main(["--root", str(tmp_path / "nope"), "--results", str(tmp_path / "res.csv"), "--dataset", "lmo", "--out", str(tmp_path)]) == 2
    assert "not a directory" in capsys.readouterr().err
    (tmp_path / "models_eval" / "obj_000010.ply").unlink()
    with pytest.raises(bop_io.BOPFormatError, match="obj_000010.ply"):
        evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo")


def test_evaluate_bop_with_workers_gives_the_same_scores(tmp_path):
    from datamodules.evaluate_bop_benchmark import make_bop_sized_set

    make_bop_sized_set(tmp_path, images=6, vertices=300)
    one = evaluate_bop_results(tmp_path, tmp_path / "results.csv", "lmo")
    two = evaluate_bop_results(tmp_path, tmp_path / "results.csv", "lmo", workers=2, progress=True)
    assert one["per_object"] == two["per_object"] and one["mean"] == two["mean"]
    assert one["mean"]["n"] > 30 and 0 < one["mean"]["ar"] < 100
