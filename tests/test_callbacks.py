from types import SimpleNamespace

import pytest
import torch

from callbacks import FiniteCheck


def test_finite_check_stops_on_a_nan_loss():
    cb = FiniteCheck()
    trainer = SimpleNamespace(current_epoch=2, global_step=17)
    cb.on_train_batch_end(trainer, None, {"loss": torch.tensor(0.5)}, None, 0)  # finite: fine
    with pytest.raises(FloatingPointError, match="non-finite training loss nan at epoch 2, step 17"):
        cb.on_train_batch_end(trainer, None, {"loss": torch.tensor(float("nan"))}, None, 3)


def test_finite_check_refuses_a_checkpoint_with_nan_weights():
    cb = FiniteCheck()
    module = torch.nn.Linear(2, 2)
    cb.on_save_checkpoint(None, module, {})
    with torch.no_grad():
        module.weight[0, 0] = float("inf")
    with pytest.raises(FloatingPointError, match="parameter weight is non-finite"):
        cb.on_save_checkpoint(None, module, {})


def test_pose_overlay_draws_gt_and_prediction_where_they_project():
    import numpy as np

    from callbacks.pose_images import GT_COLOUR, PRED_COLOUR, draw_pose_overlay

    img = np.zeros((100, 120, 3), dtype=np.float32)
    kp_gt = np.array([[10.0, 20.0], [60.0, 50.0]])
    kp_pred = np.array([[100.0, 80.0], [30.0, 70.0]])
    x2d = np.full((2, 3, 2), 90.0)
    out = draw_pose_overlay(img, x2d, kp_gt, kp_pred)
    assert out.dtype == np.uint8 and out.shape == (100, 120, 3)
    assert tuple(out[20, 10]) == GT_COLOUR and tuple(out[50, 60]) == GT_COLOUR
    assert tuple(out[80, 100]) == PRED_COLOUR
    assert out[90, 90].any()  # a hypothesis
    assert not img.any()  # the input is not modified


def test_training_logs_pose_images_to_tensorboard(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from .test_entrypoints import cfg_for

    from dgecn.run import train

    cfg = cfg_for("train", tmp_path, ["pnp=pointnet", "pnp.hidden=16", "logger=tensorboard", "trainer.max_epochs=1",
                                      "trainer.log_every_n_steps=1", "callbacks.rich_progress_bar=null", "test=false"])
    train(cfg)
    ea = EventAccumulator(str(tmp_path / "tensorboard"), size_guidance={"images": 0})
    ea.Reload()
    tags = ea.Tags()["images"]
    assert {"val/pose/0", "val/pose/3"} <= set(tags)
    im = ea.Images("val/pose/0")[0]
    assert (im.width, im.height) == (640, 480)
    assert {"train/loss", "train/loss_pose", "val/add_mean", "lr-AdamW"} <= set(ea.Tags()["scalars"])


def test_dgecn_panel_shows_depth_uncertainty_and_segmentation_where_they_are():
    import numpy as np

    from callbacks import dgecn_panel

    H, W = 8, 12
    rgb = np.full((H, W, 3), 0.5)
    depth = np.full((H, W), 1.0)
    depth[:, 6:] = 0.5  # nearer on the right
    depth[0, 0] = 0.0  # removed by the DRN
    unc = np.zeros((H, W), bool)
    unc[0, 0] = True
    seg = np.zeros((2, 3), np.int64)
    seg[1, 2] = 3  # class 3 in the bottom-right cell (4 x 4 pixels)
    p = dgecn_panel(rgb, depth, unc, seg)
    assert p.shape == (2 * H, 2 * W, 3) and p.dtype == np.uint8
    assert (p[:H, :W] == 128).all()  # the input
    depth_q = p[:H, W:]
    assert (depth_q[0, 0] == 0).all() and not (depth_q[4, 2] == depth_q[4, 9]).all()  # removed black, near != far
    assert (p[H, 0] == 255).all() and (p[H + 4, 5] == 0).all()  # uncertain white, certain black
    seg_q = p[H:, W:]
    assert (seg_q[0, 0] == 0).all() and seg_q[6, 10].sum() > 0  # background black, the object coloured
