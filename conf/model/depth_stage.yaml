# DepthStage: the backbone and the depth network (with the DRN) trained on L_d alone; it logs
# val/depth_abs_rel. Its checkpoint initialises the others with model.init_from.depth=...
defaults:
  - dgecn
  - _self_
lambdas:
  depth: 1.0
  seg: 0.0
  kp: 0.0
  pose: 0.0
  roi_depth: 0.0
  xyz: 0.0
