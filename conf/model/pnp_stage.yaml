# PnP stage: a head trained with the pose loss L_p on correspondences.
_target_: dgecn.modules.PnPStage
extractor: ${extractor}     # BOP batches; a correspondence benchmark (data=sphere) brings its own
head: ${pnp}
loss_num_points: 500
init_from:                 # parts from other runs' checkpoints (e.g. a depth_stage / corr_stage run's last.ckpt)
  depth: null              # the backbone + depth net
  extractor: null
  head: null
freeze: []                 # submodules not to train, e.g. [extractor.backbone, extractor.depth_net]
symmetric_loss: true
reproj_weight: 0.0          # + this x keypoint reprojection loss (px); logged as train/loss_reproj
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  weight_decay: 1.0e-4
scheduler_interval: epoch    # step | epoch: when the scheduler steps
scheduler:
  _target_: torch.optim.lr_scheduler.CosineAnnealingLR
  _partial_: true
  T_max: ${trainer.max_epochs}
  eta_min: 1.0e-5
