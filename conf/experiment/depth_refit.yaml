# @package _global_
# Refit a trained DGECN's depth decoders (D_A, D_B) on GT depth, everything else frozen, and test
# the whole network again. The paper's DRN learns its depth from the neighbour views alone; on
# synth that depth is what holds the pose back, and the refit with model.test_refine=icp (each pose
# aligned by ICP with the refit DRN's points in its mask, in val and test) gives the best measured
# figure from images (docs/dgecn_defaults.md). The training split needs GT depth (synth and BOP's
# PBR images have it). It keeps the default data=synth extractor=dgecn model=dgecn; the run's own
# options must match the trained run's (here profile=cpu_long, which sized it; data=lmo data.root=...
# for an LM-O run):
#   python train.py experiment=depth_refit profile=cpu_long refit_from=outputs/RUN/checkpoints/last.ckpt [model.test_refine=icp]
task_name: depth_refit
refit_from: ???           # the trained DGECN run's checkpoint (its extractor and head)
extractor:
  depth:
    loss: supervised      # L_d on the GT depth only
    object_weight: 10     # the objects' visible pixels (the ones the pose and ICP read) 10x the background's
model:
  init_from:
    extractor: ${refit_from}
    head: ${refit_from}
  freeze:                 # every part but extractor.depth_net (its decoders; the backbone stays too)
    - extractor.backbone
    - extractor.fpn
    - extractor.seg_head
    - extractor.depth_feat
    - extractor.kfa
    - extractor.fuse
    - extractor.corr_head
    - head
  lambdas:                # only L_d trains; the frozen parts' terms would cost time for no gradient
    depth: 1.0
    seg: 0.0
    kp: 0.0
    pose: 0.0
    roi_depth: 0.0
    xyz: 0.0
trainer:
  max_epochs: 2           # 768 steps on cpu_long's 384 scenes (~21 min on synth)
