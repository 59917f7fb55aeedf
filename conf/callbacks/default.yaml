model_checkpoint:          # the best validation by the monitored val metric (tested at the end of train.py); the name
                           # carries the step, since +trainer.val_check_interval validates several times an epoch
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}-step_{step:06d}"
  monitor: val/add_mean
  mode: min
  save_last: false
  auto_insert_metric_name: false
last_checkpoint:           # checkpoints/last.ckpt at every epoch end (Lightning's save_last only follows a new best)
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  enable_version_counter: false
step_checkpoint:           # ... and every N optimiser steps, so a crash mid-epoch loses at most N steps
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  every_n_train_steps: 200
  enable_version_counter: false
resume_state:              # RNG states + the loader's place in its epoch in every checkpoint: a resumed run draws what an uninterrupted one would
  _target_: callbacks.ResumeState
lr_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
rich_progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
rich_model_summary:
  _target_: lightning.pytorch.callbacks.RichModelSummary
  max_depth: 2
finite_check:
  _target_: callbacks.FiniteCheck
pose_images:
  _target_: callbacks.PoseImageLogger
  every_n_epochs: 1
  num_images: 4
dgecn_images:              # input | depth / DRN-uncertain | segmentation (image networks only)
  _target_: callbacks.DGECNImageLogger
  every_n_epochs: 1
  num_images: 2
bop_results:
  _target_: callbacks.BOPResultsWriter
  dirpath: ${paths.output_dir}
  filename: results.csv
