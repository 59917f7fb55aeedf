# @package _global_
# One batch of train/val/test: checks that a change runs end to end.
trainer:
  fast_dev_run: true
  accelerator: cpu
  devices: 1
data:
  num_workers: 0
