# @package _global_
# Sized so that `python train.py -m experiment=fig5_sphere profile=cpu` (3 heads trained, 3
# solvers evaluated) finishes within ~60 min on 2 CPU cores: every learned head sees the same
# samples (a fair comparison), a short one-cycle-like schedule with a larger lr, and 300 test
# samples per (sigma, outlier ratio) instead of 2000.
data:
  num_train: 16000
  num_val: 200
  num_test: 300
  batch_size: 32
model:
  optimizer:
    lr: 2.0e-3
trainer:
  max_epochs: 2
  accelerator: cpu
