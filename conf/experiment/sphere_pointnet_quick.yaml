# @package _global_
# A short CPU training of the PointNet-like PnP on the sphere benchmark (a few minutes).
# python train.py experiment=sphere_pointnet_quick
defaults:
  - override /data: sphere
  - override /pnp: pointnet
  - override /trainer: cpu
task_name: sphere_pointnet_quick
data:
  num_train: 4000
  num_val: 500
  num_test: 200
trainer:
  max_epochs: 8
