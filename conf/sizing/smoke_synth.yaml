# @package _global_
# profile=smoke on synth: a tiny generated set (2 train scenes x 3 views at 160 x 120), a tiny
# network (ResNet-18 at width 0.25, 64-px RoIs, a 16 x 16 grid), 2 training batches.
data:
  synth:
    scenes: 2
    test_scenes: 1
    val_scenes: 1
    views: 3
    width: 160
    height: 120
    focal: 180.0
  batch_size: 2
extractor:
  backbone:
    width: 0.25
  fpn_channels: 16
  roi_size: 64
  out_size: 16
  depth_channels: 8
  fuse_channels: 16
  num_hypotheses: 16
  kfa:
    k: 4
    channels: 8
    hidden: 8
model:
  pose_from_step: 0
trainer:
  max_epochs: 1
  limit_train_batches: 2
  limit_val_batches: 1
  log_every_n_steps: 1
  num_sanity_val_steps: 0
