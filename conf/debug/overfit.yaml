# @package _global_
# Overfit a few batches: the loss must go to ~0 if the head can learn at all.
trainer:
  overfit_batches: 2
  max_epochs: 50
  check_val_every_n_epoch: 10
data:
  num_workers: 0
