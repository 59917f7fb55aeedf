# @package _global_
# The paper's sphere protocol with Single-Stage's schedule (for a GPU):
# 20K training samples, 2K test samples per (sigma, outlier ratio), Adam-style lr 1e-4,
# 200 epochs of batch 32.
data:
  num_train: 20000
  num_val: 1000
  num_test: 2000
  batch_size: 32
model:
  optimizer:
    lr: 1.0e-4
trainer:
  max_epochs: 200
