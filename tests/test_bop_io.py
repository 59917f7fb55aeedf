import json

import numpy as np
import pytest
import trimesh

from datamodules import bop_io

from .bop_fixture import make_tiny_bop


def test_scene_files_round_trip_and_units(tmp_path):
    meta = make_tiny_bop(tmp_path)
    sdir = tmp_path / "test" / "000002"
    raw = json.loads((sdir / "scene_gt.json").read_text())
    assert raw["0"][0]["cam_t_m2c"] == pytest.approx([50.0, 0.0, 800.0])  # millimetres on disk
    gt = bop_io.load_scene_gt(sdir / "scene_gt.json")
    assert set(gt) == {0, 1}
    np.testing.assert_allclose(gt[0][0]["t"], [0.05, 0.0, 0.8])  # metres in memory
    np.testing.assert_allclose(gt[1][1]["R"], meta["gt"][1][1]["R"])
    cam = bop_io.load_scene_camera(sdir / "scene_camera.json")
    assert cam[0]["K"].shape == (3, 3) and cam[0]["depth_scale"] == 0.1


def test_camera_world_pose_and_gt_info_round_trip(tmp_path):
    cam = {5: {"K": np.eye(3), "depth_scale": 1.0, "R_w2c": np.eye(3), "t_w2c": np.array([0.1, 0.2, 0.3])}}
    bop_io.save_scene_camera(tmp_path / "c.json", cam)
    assert json.loads((tmp_path / "c.json").read_text())["5"]["cam_t_w2c"] == pytest.approx([100, 200, 300])
    np.testing.assert_allclose(bop_io.load_scene_camera(tmp_path / "c.json")[5]["t_w2c"], [0.1, 0.2, 0.3])
    info = {0: [{"bbox_obj": [1, 2, 3, 4], "bbox_visib": [1, 2, 3, 3], "px_count_all": 12, "px_count_valid": 12, "px_count_visib": 9, "visib_fract": 0.75}]}
    bop_io.save_scene_gt_info(tmp_path / "i.json", info)
    back = bop_io.load_scene_gt_info(tmp_path / "i.json")
    assert back[0][0]["px_count_visib"] == 9 and list(back[0][0]["bbox_obj"]) == [1, 2, 3, 4]


def test_models_info_symmetries_in_metres(tmp_path):
    T = np.eye(4)
    T[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    T[:3, 3] = [0.0, 0.0, 0.01]
    info = {3: {"diameter": 0.1, "min": np.zeros(3), "extents": np.ones(3) * 0.05, "symmetries_discrete": [T],
                "symmetries_continuous": [{"axis": np.array([0, 0, 1.0]), "offset": np.array([0, 0, 0.002])}]}}
    bop_io.save_models_info(tmp_path / "models_info.json", info)
    raw = json.loads((tmp_path / "models_info.json").read_text())["3"]
    assert raw["diameter"] == pytest.approx(100.0) and raw["symmetries_discrete"][0][11] == pytest.approx(10.0)
    assert raw["size_x"] == pytest.approx(50.0)
    back = bop_io.load_models_info(tmp_path / "models_info.json")[3]
    assert back["diameter"] == pytest.approx(0.1)
    np.testing.assert_allclose(back["symmetries_discrete"][0], T)
    np.testing.assert_allclose(back["symmetries_continuous"][0]["offset"], [0, 0, 0.002])
    np.testing.assert_allclose(back["extents"], [0.05] * 3)


def test_model_ply_is_millimetres_on_disk(tmp_path):
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    bop_io.save_model(tmp_path / "obj_000001.ply", box)
    raw = trimesh.load(tmp_path / "obj_000001.ply", process=False)
    assert np.ptp(np.asarray(raw.vertices), axis=0) == pytest.approx([100, 200, 300])
    m = bop_io.load_model(tmp_path / "obj_000001.ply")
    assert np.ptp(np.asarray(m.vertices), axis=0) == pytest.approx([0.1, 0.2, 0.3])


def test_depth_png_to_metres(tmp_path):
    import cv2

    raw = np.array([[0, 1000], [5000, 65535]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), raw)
    d = bop_io.load_depth(tmp_path / "d.png", depth_scale=0.1)
    np.testing.assert_allclose(d, raw.astype(np.float32) * 0.1 / 1000, rtol=1e-6)


def test_results_csv_exact_format_and_round_trip(tmp_path):
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    rows = [bop_io.BOPResult(2, 7, 5, 0.9, R, np.array([0.01, -0.02, 0.5]), 0.25)]
    path = tmp_path / "res_lmo-test.csv"
    bop_io.save_bop_results(path, rows)
    lines = path.read_text().splitlines()
    assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time"
    fields = lines[1].split(",")
    assert fields[:4] == ["2", "7", "5", "0.9"]
    assert [float(v) for v in fields[4].split(" ")] == R.reshape(9).tolist()
    assert [float(v) for v in fields[5].split(" ")] == pytest.approx([10.0, -20.0, 500.0])
    back = bop_io.load_bop_results(path)[0]
    np.testing.assert_allclose(back.R, R)
    np.testing.assert_allclose(back.t, [0.01, -0.02, 0.5])
    assert (back.scene_id, back.im_id, back.obj_id, back.score, back.time) == (2, 7, 5, 0.9, 0.25)


@pytest.mark.parametrize(
    "content, match",
    [
        ("{not json", "not valid JSON"),
        ('{"0": [{"cam_R_m2c": [1,0,0,0,1,0,0,0,1], "cam_t_m2c": [0,0,1]}]}', "missing key 'obj_id'"),
        ('{"0": [{"cam_R_m2c": [1,0,0], "cam_t_m2c": [0,0,1], "obj_id": 1}]}', "cam_R_m2c must have 9 values"),
        ('[1, 2]', "expected a JSON object"),
    ],
)
def test_bad_scene_gt_names_file_and_key(tmp_path, content, match):
    p = tmp_path / "scene_gt.json"
    p.write_text(content)
    with pytest.raises(bop_io.BOPFormatError, match=match) as e:
        bop_io.load_scene_gt(p)
    assert str(p) in str(e.value)


def test_bad_files_errors(tmp_path):
    with pytest.raises(bop_io.BOPFormatError, match="file not found"):
        bop_io.load_scene_camera(tmp_path / "missing.json")
    (tmp_path / "mi.json").write_text('{"1": {"min_x": 0}}')
    with pytest.raises(bop_io.BOPFormatError, match="missing key 'diameter' in object 1"):
        bop_io.load_models_info(tmp_path / "mi.json")
    (tmp_path / "t.json").write_text('[{"scene_id": 1, "im_id": 2, "obj_id": 3}]')
    with pytest.raises(bop_io.BOPFormatError, match="missing key 'inst_count' in target 0"):
        bop_io.load_test_targets(tmp_path / "t.json")
    (tmp_path / "r.csv").write_text("scene_id,im_id,obj_id,score,R,t\n")
    with pytest.raises(bop_io.BOPFormatError, match="header must be"):
        bop_io.load_bop_results(tmp_path / "r.csv")
    (tmp_path / "r.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,1 0 0 0 1 0 0 0,0 0 1,-1\n")
    with pytest.raises(bop_io.BOPFormatError, match="line 2: R needs 9 values"):
        bop_io.load_bop_results(tmp_path / "r.csv")
    (tmp_path / "bad.ply").write_text("garbage")
    with pytest.raises(bop_io.BOPFormatError, match="bad.ply"):
        bop_io.load_model(tmp_path / "bad.ply")
