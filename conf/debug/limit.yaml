# @package _global_
# A few batches of every loop for a few epochs.
trainer:
  max_epochs: 3
  limit_train_batches: 20
  limit_val_batches: 5
  limit_test_batches: 5
data:
  num_workers: 0
