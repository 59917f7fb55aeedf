# DGECN end to end: L = l1 L_d + l2 L_s + l3 L_k + l4 L_p (paper eq. 3).
# The paper gives no lambda values (ours, docs/dgecn_defaults.md): L_s (focal, ~0.1-1) and L_d (photometric, ~0.1-0.3)
# at 1; L_k is a distance in grid cells (~1-20), at 0.1 so it does not drown the others;
# L_p in metres (~0.01-1) at 1, switched on after pose_from_step steps, when the hypotheses have
# started to make sense (a head trained on noise at the start only slows the extractor down).
_target_: dgecn.modules.DGECN
extractor: ${extractor}
head: ${pnp}
lambdas:
  depth: 1.0
  seg: 1.0
  kp: 0.1
  pose: 1.0
  roi_depth: 1.0           # extractor.roi_depth=refine: its log-L1 on the GT depth (our addition; ~0.05-0.5, as L_d)
  xyz: 1.0                 # extractor.xyz_aux: L1 on the normalised model coordinates (our addition; ~0.3 at the start; GDR-Net's paper weighs its L_xyz at 1)
pose_from_step: 200
pose_grad_x2d: true        # L_p's gradient reaches the hypotheses' 2D positions (the keypoints); false: they learn from L_k alone
test_instances: pred      # pred (segmentation) | gt (isolates the pose stage) | file (data.detections)
test_depth: pred          # pred (the DRN) | gt: val/test read the GT depth map where known (the pose a perfect depth net would give)
test_refine: none         # none | depth | icp (ours, not the paper's; off by default, the paper's method): at val/test
                          # depth: move each pose along its ray until the model rendered at it meets the hypotheses' 3D points in depth
                          # (dgecn/pnp/depth_refine.py; pays with exact depth, model.test_depth=gt);
                          # icp: align the model with the RoI's dense depth points inside its predicted mask (dgecn/pnp/icp_refine.py;
                          # pays where the DRN's depth is good on the objects, e.g. after experiment=depth_refit). Figures: docs/dgecn_defaults.md
depth_refine:             # test_refine=depth
  iterations: 3           # converged by 3 on synth (5 gave the same)
  cells_per_diameter: 16  # z-buffer cells across the object's projected diameter
  points: 2000            # model points rendered per object (stride subsample of models_eval)
icp_refine:               # test_refine=icp; chosen on the synth val split (docs/dgecn_defaults.md)
  iterations: 20          # point-to-point ICP steps at most
  points: 500             # model points each observed point looks for its nearest in (stride subsample of models_eval)
  max_points: 256         # the RoI's observed points (of up to out_size^2 in the mask) that take part, evenly spread
  trim: 1.0               # the fraction of the closest pairs each step fits (1 = all)
  starts: 1               # ICP from the pose and starts-1 turns of it by start_angle, the result that fits the surface best (RMS) kept,
                          # then gated by accept_ratio
  start_angle: 0.5        # radians (0.5 = 29 deg: the heads' median rotation error on synth is ~20 deg)
  accept_ratio: 0.5       # keep ICP's pose only where its RMS point-to-model distance is below this x the head's pose's (without the
                          # gate ICP drifts where the DRN's object shape is poor)
loss_num_points: 500
init_from:                 # parts from other runs' checkpoints (e.g. a depth_stage / corr_stage run's last.ckpt)
  depth: null              # the backbone + depth net
  extractor: null
  head: null
freeze: []                 # submodules not to train, e.g. [extractor.backbone, extractor.depth_net]
lr_scales: {}              # submodule -> LR factor, e.g. {extractor: {backbone: 0.1}} = +model.lr_scales.extractor.backbone=0.1 (the longest name wins)
bn_eval: []                # submodules whose BatchNorm keeps its running statistics in training, e.g. [extractor.backbone]
symmetric_loss: true
rotation_term: 1.0          # + this x L_p(R, t_gt) in the pose term (0 = the paper's L_p alone)
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 1.0e-3
  weight_decay: 1.0e-4
scheduler_interval: step
scheduler:                # per step: warm-up, then cosine to 1 % (total_steps from the trainer)
  _target_: dgecn.modules.schedules.warmup_cosine
  _partial_: true
  warmup: 0.05
  floor: 0.01
