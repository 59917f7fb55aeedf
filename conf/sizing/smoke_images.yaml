# @package _global_
# profile=smoke's network on images (shared by smoke_synth, smoke_lmo, smoke_ycbv): ResNet-18 at
# width 0.25, 64-px RoIs, a 16 x 16 grid, batch 2, 2 training batches of 1 epoch: every cell of a
# sweep runs end to end in seconds (nothing is measured). The ResNet's every field is set here,
# so it replaces the default Lite0 (a group override is not allowed in a sizing file).
data:
  batch_size: 2
extractor:
  backbone:
    name: resnet
    depth: 18
    width: 0.25
    weights: null
    channels_last: false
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
