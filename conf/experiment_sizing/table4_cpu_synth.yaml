# @package _global_
# experiment=table4 profile=cpu data=synth: each of the four depth cells trains DGECN from scratch
# (they differ in the extractor's layers), 8 epochs (128 steps) with L_p from step 40: ~8 min a cell.
trainer:
  max_epochs: 8
model:
  pose_from_step: 40
