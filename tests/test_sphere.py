import math

import numpy as np
import pytest
import torch

from datamodules.sphere import (
    SPHERE_RADIUS,
    SphereCamera,
    SphereDataModule,
    SphereDataset,
    cube_keypoints,
    render_sphere,
)
from dgecn.extractors import Correspondences


def test_sample_contract_and_determinism():
    ds = SphereDataset(5, sigma=3.0, outlier_ratio=0.1, seed=1)
    a, b = ds[2], ds[2]
    for k in ("x2d", "feat", "R_gt", "t_gt"):
        assert torch.equal(a[k], b[k])
    assert not torch.equal(ds[1]["x2d"], a["x2d"])
    assert a["x2d"].shape == (8, 200, 2) and a["x3d"].shape == (8, 200, 3) and a["feat"].shape == (8, 200, 6)
    R = a["R_gt"].double()
    assert torch.allclose(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-5)
    assert -2 <= a["t_gt"][0] <= 2 and -2 <= a["t_gt"][1] <= 2 and 4 <= a["t_gt"][2] <= 8
    # x3d repeats the keypoint of each group
    assert torch.allclose(a["x3d"][:, 0], torch.as_tensor(cube_keypoints(), dtype=torch.float32))
    assert torch.equal(a["x3d"][:, 0], a["x3d"][:, -1])


def test_outlier_ratio_and_noise_level():
    ds = SphereDataset(40, sigma=6.0, outlier_ratio=0.3, seed=2)
    res, n_in, n_all = [], 0, 0
    for i in range(40):
        s = ds[i]
        inl = s["inlier"]
        assert (inl.sum(1) == 140).all()  # exactly round(0.3 * 200) outliers per keypoint
        res.append((s["x2d"] - s["kp2d_gt"][:, None])[inl])
        n_in, n_all = n_in + int(inl.sum()), n_all + inl.numel()
    res = torch.cat(res)
    assert res.std().item() == pytest.approx(6.0, rel=0.05)
    assert res.mean(0).abs().max().item() < 0.3
    clean = SphereDataset(3, 0.0, 0.0)[0]
    assert torch.allclose(clean["x2d"], clean["kp2d_gt"][:, None].expand(-1, 200, -1))


def test_features_are_the_rendered_image_and_depth():
    ds = SphereDataset(3, sigma=2.0, outlier_ratio=0.3, seed=3)
    s = ds[0]
    cam = ds.cam
    R, t = s["R_gt"].double().numpy(), s["t_gt"].double().numpy()
    uv = np.floor(s["x2d"].reshape(-1, 2).double().numpy() + 0.5).astype(int)
    rgb, xyz = render_sphere(uv[:, 0], uv[:, 1], R, t, cam)
    np.testing.assert_allclose(s["feat"].reshape(-1, 6).numpy(), np.concatenate((xyz, rgb), 1), atol=1e-5)
    hit = xyz[:, 2] > 0
    # object points lie on the sphere and project back onto their pixel
    np.testing.assert_allclose(np.linalg.norm(xyz[hit] - t, axis=1), SPHERE_RADIUS, atol=1e-6)
    proj = xyz[hit, :2] / xyz[hit, 2:] * cam.focal + cam.K[:2, 2]
    np.testing.assert_allclose(proj, uv[hit], atol=1e-6)
    # background pixels inside the image show the gradient, outside the image zeros
    bg = ~hit & (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
    np.testing.assert_allclose(rgb[bg, 0], uv[bg, 0] / 640.0)
    # most outliers land on the background; noise-free inliers inside the image land on the
    # sphere (the cube's corners lie on it; only those exactly on the limb may round off it)
    assert hit[~s["inlier"].reshape(-1).numpy()].mean() < 0.6
    clean = SphereDataset(20, sigma=0.0, outlier_ratio=0.0, seed=3)
    feats = torch.stack([clean[i]["feat"][:, 0] for i in range(20)]).reshape(-1, 6)
    kp = torch.stack([clean[i]["kp2d_gt"] for i in range(20)]).reshape(-1, 2)
    in_image = (kp[:, 0] >= 0) & (kp[:, 0] < 639.5) & (kp[:, 1] >= 0) & (kp[:, 1] < 479.5)
    assert (feats[in_image, 2] > 0).double().mean() > 0.9


def test_roi_is_the_visible_silhouette_box():
    ds = SphereDataset(6, 0.0, 0.1, seed=4)
    v, u = np.mgrid[0:480, 0:640]
    for i in range(6):
        s = ds[i]
        _, xyz = render_sphere(u.ravel(), v.ravel(), s["R_gt"].double().numpy(), s["t_gt"].double().numpy(), ds.cam)
        hit = xyz[:, 2] > 0
        us, vs = u.ravel()[hit], v.ravel()[hit]
        c, half = s["roi_center"].numpy(), s["roi_scale"].item() / 2
        box = np.array([us.min() - 0.5, vs.min() - 0.5, us.max() + 0.5, vs.max() + 0.5])
        # the square RoI contains every silhouette pixel and is tight along the longer side
        assert (np.abs(us - c[0]) <= half + 1e-3).all() and (np.abs(vs - c[1]) <= half + 1e-3).all()
        assert max(box[2] - box[0], box[3] - box[1]) == pytest.approx(2 * half, abs=1.5)


def test_features_at_the_source_pixel():
    ds = SphereDataset(2, 3.0, 0.2, seed=6, feature_at="source")
    s = ds[1]
    pix = s["pixels"].numpy()
    rgb, xyz = render_sphere(pix[:, 0], pix[:, 1], s["R_gt"].double().numpy(), s["t_gt"].double().numpy(), ds.cam)
    expect = np.concatenate((xyz, rgb), 1)
    for g in range(8):
        np.testing.assert_allclose(s["feat"][g].numpy(), expect, atol=1e-5)
    with pytest.raises(ValueError, match="feature_at"):
        SphereDataset(2, 0.0, 0.0, feature_at="centre")


def test_render_sphere_full_image_silhouette_area():
    cam = SphereCamera()
    t = np.array([0.0, 0.0, 5.0])
    v, u = np.mgrid[0:480, 0:640]
    _, xyz = render_sphere(u.ravel(), v.ravel(), np.eye(3), t, cam)
    area = (xyz[:, 2] > 0).sum()
    # silhouette of a sphere on the axis: a disc of radius f r / sqrt(z^2 - r^2)
    r_px = cam.focal * SPHERE_RADIUS / math.sqrt(25 - SPHERE_RADIUS**2)
    assert area == pytest.approx(math.pi * r_px**2, rel=0.01)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"sigma": -1.0, "outlier_ratio": 0.1}, "sigma"),
        ({"sigma": 1.0, "outlier_ratio": 1.5}, "outlier_ratio"),
        ({"sigma": 1.0, "outlier_ratio": (0.3, 0.1)}, "outlier_ratio"),
        ({"sigma": 1.0, "outlier_ratio": 0.1, "num_hypotheses": 3}, "num_hypotheses"),
    ],
)
def test_invalid_dataset_parameters_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SphereDataset(4, **kwargs)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"test_sigmas": [0, -3]}, "data.test_sigmas"),
        ({"test_outlier_ratio": 1.2}, "data.test_outlier_ratio"),
        ({"num_hypotheses": 2}, "data.num_hypotheses"),
        ({"num_keypoints": 9}, "data.num_keypoints"),
        ({"num_train": -1}, "data.num_train"),
    ],
)
def test_invalid_datamodule_parameters_name_the_option(kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        SphereDataModule(**kwargs)


def test_datamodule_conditions_and_batches():
    dm = SphereDataModule(num_train=10, num_val=4, num_test=3, test_sigmas=[0, 5], test_outlier_ratio=0.3, batch_size=4)
    dm.setup()
    assert dm.test_conditions == [{"sigma": 0.0, "outlier_ratio": 0.3}, {"sigma": 5.0, "outlier_ratio": 0.3}]
    loaders = dm.test_dataloader()
    assert len(loaders) == 2 and len(loaders[0].dataset) == 3
    batch = next(iter(dm.train_dataloader()))
    corr = batch["corr"]
    assert isinstance(corr, Correspondences)
    assert corr.x2d.shape == (4, 8, 200, 2) and corr.feat.shape == (4, 8, 200, 6)
    assert batch["R_gt"].shape == (4, 3, 3) and corr.K.shape == (4, 3, 3)
    # source pixels are integer pixels anywhere in the image (Single-Stage's simulator)
    pix = batch["pixels"]
    assert pix.shape == (4, 200, 2) and (pix >= 0).all() and (pix[..., 0] < 640).all() and (pix[..., 1] < 480).all()
    # the SITE nominal resolution makes delta_z ~ 1 for the sphere
    from dgecn.geometry import site_encode

    dz = site_encode(batch["t_gt"], corr.K, corr.roi_center, corr.roi_scale, corr.site_out_res)[:, 2]
    assert ((dz > 0.3) & (dz < 1.5)).all()
    val = next(iter(dm.val_dataloader()))["t_gt"]
    assert not torch.equal(val, batch["t_gt"])
