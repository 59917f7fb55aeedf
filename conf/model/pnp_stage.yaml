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
lr_scales: {}              # submodule -> LR factor, e.g. {extractor: {backbone: 0.1}} = +model.lr_scales.extractor.backbone=0.1 (the longest name wins)
bn_eval: []                # submodules whose BatchNorm keeps its running statistics in training, e.g. [extractor.backbone]
symmetric_loss: true
rotation_term: 1.0          # + this x L_p(R, t_gt): the rotation's own signal (0 = the paper's L_p alone)
reproj_weight: 0.0          # + this x keypoint reprojection loss (px); logged as train/loss_reproj
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  weight_decay: 1.0e-4
scheduler_interval: step     # step | epoch: when the scheduler steps
scheduler:                   # per step: warm-up, then cosine to 1 % (total_steps from the trainer);
  _target_: dgecn.modules.schedules.warmup_cosine   # a per-epoch cosine over 2 epochs never annealed
  _partial_: true
  warmup: 0.05
  floor: 0.01
