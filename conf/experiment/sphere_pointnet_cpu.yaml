# @package _global_
# A CPU-sized training of the PointNet-like PnP on the sphere benchmark:
#   python train.py experiment=sphere_pointnet_cpu
# Measured on 2 CPU cores: ~22 min; validation ADD 1.28 m after epoch 1 -> 0.67 m after epoch 8
# (the head is far from converged; Single-Stage trains it for 200 epochs on a GPU).
defaults:
  - override /data: sphere
  - override /extractor: simulated   # the sphere brings its correspondences; PnPStage reads them
  - override /model: pnp_stage
  - override /pnp: pointnet
  - override /trainer: cpu
task_name: sphere_pointnet_cpu
data:
  batch_size: 32
  num_val: 500
  num_test: 500
trainer:
  max_epochs: 8
