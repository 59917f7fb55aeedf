"""VSD (BOP 2019): hand-built depth images, and AR_VSD through the evaluator on rendered depth."""

import numpy as np
import pytest

from datamodules import bop_io
from datamodules.evaluate_bop import evaluate_bop_results, format_table
from datamodules.render import Mesh, NumpyRenderer
from dgecn.metrics.vsd import VSD_TAUS, depth_to_distance, vsd

from .bop_fixture import K, make_tiny_bop
from .test_evaluate_bop import write_results

K_SMALL = np.array([[100.0, 0, 20], [0, 100.0, 15], [0, 0, 1]])


def patch(depth: float, cols: slice, shape=(30, 40)) -> np.ndarray:
    d = np.zeros(shape)
    d[10:20, cols] = depth
    return d


def test_distance_image_is_the_length_along_each_ray():
    d = depth_to_distance(np.full((30, 40), 2.0), K_SMALL)
    assert d[15, 20] == pytest.approx(2.0)  # the principal point
    assert d[15, 30] == pytest.approx(2.0 * np.sqrt(1 + 0.1**2))  # 10 px off at f = 100
    assert depth_to_distance(np.zeros((30, 40)), K_SMALL).max() == 0.0


def test_vsd_of_hand_built_depth_images():
    gt = patch(1.0, slice(10, 20))
    test = gt.copy()
    assert np.all(vsd(gt, gt, test, K_SMALL, diameter=0.1) == 0.0)
    # the same pixels 2 cm behind the GT (visible through V_gt): every pixel misaligned by
    # ~0.2 diameters (x the ray factor, <= 1.0006 here) -> error 1 for tau <= 0.2, 0 above
    e = vsd(patch(1.02, slice(10, 20)), gt, test, K_SMALL, diameter=0.1)
    taus = np.asarray(VSD_TAUS)
    assert np.all(e[taus <= 0.2] == 1.0) and np.all(e[taus > 0.201] == 0.0)
    # half the estimate's pixels outside the GT's: xor 10 x 10 of a union of 10 x 15
    e = vsd(patch(1.0, slice(15, 25)), gt, test, K_SMALL, diameter=0.1)
    assert np.allclose(e, 100 / 150)
    # an estimate hidden behind the measured surface by more than delta is not visible: all xor
    e = vsd(patch(1.5, slice(25, 35)), gt, test + patch(1.0, slice(25, 35)), K_SMALL, diameter=0.1)
    assert np.all(e == 1.0)
    # nothing visible at all -> 1
    assert np.all(vsd(np.zeros((30, 40)), np.zeros((30, 40)), test, K_SMALL, diameter=0.1) == 1.0)


def _add_depth_images(root, gt):
    """Render each GT image's depth (both objects) into the tiny fixture, as BOP PNGs."""
    import cv2

    r = NumpyRenderer()
    meshes = {}
    for oid in (1, 10):
        m = bop_io.load_model(root / "models_eval" / f"obj_{oid:06d}.ply")
        meshes[oid] = Mesh(np.asarray(m.vertices), np.asarray(m.faces), np.zeros((len(m.vertices), 3)))
    ddir = root / "test" / "000002" / "depth"
    ddir.mkdir(parents=True)
    for iid, insts in gt.items():
        depth = r.render([meshes[g["obj_id"]] for g in insts], [(g["R"], g["t"]) for g in insts], K, (640, 480)).depth
        cv2.imwrite(str(ddir / f"{iid:06d}.png"), np.round(depth * 1000 / 0.1).astype(np.uint16))  # depth_scale 0.1 mm


def test_evaluator_computes_ar_vsd_where_the_split_has_depth(tmp_path):
    meta = make_tiny_bop(tmp_path)
    write_results(tmp_path / "res.csv", meta["gt"])
    no_depth = evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo")
    assert "ar_vsd" not in no_depth["mean"]
    with pytest.raises(FileNotFoundError, match="--vsd needs the depth image"):
        evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo", vsd=True)
    _add_depth_images(tmp_path, meta["gt"])
    out = evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo")
    o1, o10 = out["per_object"]["1"], out["per_object"]["10"]
    # object 1: exact in image 0 (correct at all 10 x 10 (tau, theta)); 5 cm sideways in image 1
    # (mostly outside the GT's visible surface): fails every theta <= 0.5
    assert o1["ar_vsd"] == pytest.approx(50.0)
    # object 10: rotated about its symmetry axis (the same surface up to the 64 facets' edges), and
    # one missing
    assert 45.0 <= o10["ar_vsd"] <= 50.0
    assert out["mean"]["ar_vsd"] == pytest.approx((o1["ar_vsd"] + o10["ar_vsd"]) / 2)
    assert o1["ar"] == pytest.approx((o1["ar_mssd"] + o1["ar_mspd"] + o1["ar_vsd"]) / 3)
    assert out["per_object"]["1"]["ar_mssd"] == no_depth["per_object"]["1"]["ar_mssd"]  # the other scores are unchanged
    assert "AR_VSD (BOP19)" in format_table(out)
    assert "ar_vsd" not in evaluate_bop_results(tmp_path, tmp_path / "res.csv", "lmo", vsd=False)["mean"]
