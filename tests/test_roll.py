"""The camera-roll augmentation (``data.augment.roll_prob``): a rolled training view is the view of
a rolled camera, in its image, depth, masks, poses, keypoint targets and neighbour views."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from datamodules.augment import Augment
from datamodules.bop import BOPDataset, collate_bop
from datamodules.registry import ObjectRegistry
from datamodules.roll import mask_bbox, roll_matrices, roll_motion, roll_pose, rolled_bbox
from dgecn.losses import photometric_loss

ROLL_ONLY = dict(color_prob=0.0, blur_prob=0.0, noise_prob=0.0, bg_prob=0.0, roll_prob=1.0, roll_deg=30.0)


def _project(K: np.ndarray, X: np.ndarray) -> np.ndarray:
    uvw = X @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def test_the_roll_moves_every_projection_by_its_pixel_map():
    """For any K (fx != fy included), the projection of ``Rz X`` is ``A`` applied to the
    projection of ``X``; poses and motions compose as the rolled camera's."""
    rng = np.random.default_rng(0)
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    X = rng.uniform([-0.2, -0.2, 0.4], [0.2, 0.2, 1.2], (50, 3))
    for angle in (0.3, -0.5, np.pi / 2):
        Rz, A = roll_matrices(K, angle)
        assert np.allclose(Rz @ Rz.T, np.eye(3)) and np.isclose(np.linalg.det(Rz), 1.0)
        uv = _project(K, X)
        assert np.allclose(_project(K, X @ Rz.T), np.c_[uv, np.ones(len(uv))] @ A.T, atol=1e-9)
        R, t = np.linalg.qr(rng.normal(size=(3, 3)))[0], rng.normal(size=3)
        R2, t2 = roll_pose(R, t, Rz)
        P = rng.normal(size=(5, 3))
        assert np.allclose(P @ R2.T + t2, (P @ R.T + t) @ Rz.T)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = np.linalg.qr(rng.normal(size=(3, 3)))[0], rng.normal(size=3)
        T2 = roll_motion(T, Rz)  # a target point, rolled, moved to the rolled neighbour
        Xn = X @ T[:3, :3].T + T[:3, 3]
        assert np.allclose((X @ Rz.T) @ T2[:3, :3].T + T2[:3, 3], Xn @ Rz.T)
    assert np.allclose(roll_matrices(K, 0.0)[1], np.eye(3)[:2])


def test_boxes_of_masks_and_of_rolled_boxes():
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True
    assert mask_bbox(m).tolist() == [3, 2, 6, 3] and mask_bbox(np.zeros((4, 4), bool)) is None
    K = np.array([[100.0, 0, 6.0], [0, 100.0, 5.0], [0, 0, 1]])
    _, A = roll_matrices(K, np.pi / 2)  # a quarter turn about (6, 5): a 6 x 3 box becomes 3 x 6
    box = rolled_bbox(np.array([3.0, 4.0, 6.0, 2.0]), A, (12, 10))
    assert np.allclose(box, [5.0, 2.0, 2.0, 6.0])
    assert rolled_bbox(np.array([3.0, 4.0, 6.0, 2.0]), np.array([[1.0, 0, 100], [0, 1, 0]]), (12, 10)) is None


def test_the_roll_draw_and_its_options():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert Augment().roll_angle(rng) is None and rng.bit_generator.state == state  # off: no draw, the other draws unchanged
    angles = [Augment(roll_prob=1.0, roll_deg=20.0).roll_angle(rng) for _ in range(200)]
    assert max(abs(a) for a in angles) <= np.deg2rad(20.0) and np.std(angles) > np.deg2rad(8)
    assert sum(Augment(roll_prob=0.5).roll_angle(rng) is None for _ in range(400)) in range(150, 250)
    with pytest.raises(ValueError, match="data.augment.roll_prob"):
        Augment(roll_prob=1.5)
    with pytest.raises(ValueError, match="data.augment.roll_deg"):
        Augment(roll_deg=-1.0)


def _surface_distance_mm(reg: ObjectRegistry, obj_id: int, pts: np.ndarray) -> np.ndarray:
    mesh = reg.mesh(obj_id)
    samples, _ = trimesh.sample.sample_surface(mesh, 40000, seed=0)
    return cKDTree(samples).query(pts)[0] * 1000.0


def test_a_rolled_view_is_the_view_of_a_rolled_camera(root):
    """On real synth views: the rolled depth, back-projected inside each rolled visible mask and
    moved into the model frame with the rolled pose, lies on the object's surface as closely as
    the stored view's does; the crop's keypoint targets are the rolled pose's projections; the
    boxes are the rolled masks'; the corners the stored view did not see are invalid."""
    reg = ObjectRegistry(root)
    plain = BOPDataset(root, ["train_pbr"], reg, train=True, augment=None, num_neighbours=2)
    rolled = BOPDataset(root, ["train_pbr"], reg, train=True, augment=Augment(**ROLL_ONLY), num_neighbours=2)
    torch.manual_seed(0)
    checked = 0
    for idx in range(3):
        a, b = plain[idx], rolled[idx]
        assert not torch.equal(a["rgb"], b["rgb"])
        valid = b["image_valid"][0]
        assert valid[b["rgb"].shape[1] // 2, b["rgb"].shape[2] // 2] and not valid.all() and valid.float().mean() > 0.6
        assert (b["depth"][0][~valid] == 0).all() and (b["seg"][~valid] == 0).all()
        far = ~torch.nn.functional.max_pool2d(valid[None, None].float(), 3, 1, 1)[0, 0].bool()  # a pixel off the valid region's edge
        assert far.any() and (b["rgb"][:, far] == 0).all()  # (on the edge the bilinear image blends with the 0 outside)
        assert torch.equal(b["rgb_unaugmented"], b["rgb"])  # no photometric change: the rolled view is the target as it is
        K = b["K"].numpy().astype(np.float64)
        for item in (a, b):
            for inst in item["instances"]:
                obj, R, t = int(inst["obj_id"]), inst["R"].numpy().astype(np.float64), inst["t"].numpy().astype(np.float64)
                on = (item["seg"] == obj).numpy() & (item["depth"][0] > 0).numpy()
                vs, us = np.nonzero(on)
                if len(us) < 20:
                    continue
                X = np.stack((us, vs, np.ones_like(us)), -1) @ np.linalg.inv(K).T * item["depth"][0].numpy()[vs, us, None]
                d = _surface_distance_mm(reg, obj, (X - t) @ R)
                assert np.median(d) < 3.0, (item is b, obj, np.median(d))
                # the crop's keypoint targets: the keypoints projected with K_crop and this pose
                kp = inst["kp3d"].numpy().astype(np.float64) @ R.T + t
                assert np.allclose(_project(inst["K_crop"].numpy().astype(np.float64), kp), inst["kp2d"].numpy(), atol=1e-3)
                if item is b:  # the box is the rolled mask's: inside the image, around the object's pixels
                    x, y, w, h = inst["bbox"].tolist()
                    H, W = item["rgb"].shape[1:]
                    assert 0 <= x and 0 <= y and 0 < w and 0 < h and x + w <= W and y + h <= H
                    if sum(int(i["obj_id"]) == obj for i in item["instances"]) == 1:  # its pixels are this instance's
                        assert (x <= us.min()) and (us.max() < x + w) and (y <= vs.min()) and (vs.max() < y + h)
                    checked += 1
    assert checked >= 3


def test_the_rolled_neighbours_and_their_motion_explain_the_rolled_view(root):
    """Warping the rolled neighbours with the rolled view's GT depth and the rolled motion
    reproduces it: the photometric loss of the GT depth is far below a perturbed depth's and
    below the stored motion's (the same motion conjugated by the roll: its angle and its
    translation's length are the stored ones); ``image_valid`` keeps the corners out; the batch
    stacks it, all true for an unrolled item of a rolling dataset, absent without the option."""
    reg = ObjectRegistry(root)
    kw = dict(train=True, num_neighbours=2, neighbour_order="pose")
    ds = BOPDataset(root, ["train_pbr"], reg, augment=Augment(**ROLL_ONLY), **kw)
    stored = BOPDataset(root, ["train_pbr"], reg, augment=None, **kw)
    torch.manual_seed(1)
    batch = collate_bop([ds[0], ds[1]])
    plain = collate_bop([stored[0], stored[1]])
    assert batch["neighbours_valid"].all() and batch["image_valid"].shape == (2, 1, *batch["rgb"].shape[-2:])
    T, T0 = batch["neighbours_T"].double(), plain["neighbours_T"].double()
    assert not torch.allclose(T, T0, atol=1e-3)
    angle = lambda M: torch.arccos(((M[..., :3, :3].diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1))
    assert torch.allclose(angle(T), angle(T0), atol=1e-4) and torch.allclose(T[..., :3, 3].norm(dim=-1), T0[..., :3, 3].norm(dim=-1), atol=1e-5)
    valid = batch["image_valid"]
    gt = batch["depth"].clone()
    gt[(gt == 0) & valid] = 2.0  # no GT depth: far away
    gt[~valid] = 1.0
    rgb, K, nbr, ok = batch["rgb_unaugmented"], batch["K"], batch["neighbours_rgb"], batch["neighbours_valid"]
    loss_gt = photometric_loss(rgb, gt, K, nbr, batch["neighbours_T"], ok, image_valid=valid)
    for wrong in (gt * 0.85, gt * 1.15):
        assert loss_gt < 0.5 * photometric_loss(rgb, wrong, K, nbr, batch["neighbours_T"], ok, image_valid=valid)
    assert loss_gt < 0.5 * photometric_loss(rgb, gt, K, nbr, plain["neighbours_T"], ok, image_valid=valid)
    # the corners: counted without image_valid (where a black corner warps onto a neighbour's image), not with it
    assert photometric_loss(rgb, gt, K, nbr, batch["neighbours_T"], ok, automask=False) > photometric_loss(rgb, gt, K, nbr, batch["neighbours_T"], ok,
                                                                                                          automask=False, image_valid=valid)
    barely = BOPDataset(root, ["train_pbr"], reg, augment=Augment(**dict(ROLL_ONLY, roll_prob=1e-9)), **kw)[0]
    assert barely["image_valid"].all() and torch.equal(barely["rgb"], stored[0]["rgb"])
    assert "image_valid" not in BOPDataset(root, ["train_pbr"], reg, augment=Augment(), **kw)[0]


def test_dgecn_depth_loss_on_a_rolled_batch_prefers_the_true_depth(root):
    """L_d of the DGECN extractor (at its half-size photometric scale) on a rolled training
    batch: the rolled GT depth in both decoders scores far below a perturbed one, so the
    corners' mask survives the downsampling and the rolled motion reaches the loss."""
    from dgecn.extractors import DGECNExtractor

    reg = ObjectRegistry(root)
    ds = BOPDataset(root, ["train_pbr"], reg, train=True, augment=Augment(**ROLL_ONLY), num_neighbours=2, neighbour_order="pose")
    torch.manual_seed(2)
    batch = collate_bop([ds[0], ds[1]])
    small = dict(backbone={"depth": 18, "width": 0.25}, fpn_channels=16, roi_size=64, out_size=16, depth_channels=8, fuse_channels=16,
                 kfa={"k": 4, "channels": 8, "hidden": 8}, num_hypotheses=16,
                 depth={"min_depth": 0.2, "max_depth": 1.2, "photometric_scale": 0.5, "smoothness": 0.0})
    ex = DGECNExtractor(reg.objects, **small)
    out = ex(batch)
    gt = batch["depth"].clone()
    gt[gt == 0] = 2.0
    losses = {}
    for name, d in (("gt", gt), ("near", gt * 0.85), ("far", gt * 1.15)):
        for k in ("a", "b"):
            out["image"][f"depth_{k}"] = d
        losses[name] = ex.losses(out, batch)["loss_depth"].item()
    assert losses["gt"] < 0.6 * min(losses["near"], losses["far"]), losses
