# @package _global_
# profile=cpu on the built-in synth data, 2 CPU cores: 12 epochs of 128 training images (16
# scenes of version 1; 192 steps; ~7-11 min per extractor with Lite0), L_p from step 60. This is Table 1's
# first stage (each extractor on its own losses); the tables' other stages have their own sizes
# in conf/experiment_sizing/{table1,table4}_cpu_synth.yaml. With the default Lite0 backbone
# (ImageNet-pretrained): at equal wall time its keypoints are 2x closer than the from-scratch
# ResNet's (issue 9's note).
data:
  synth:                 # the 16 scenes (128 images) of version 1 the tables were measured on
    scenes: 16
    version: 1
    gt_info: in_image    # ... and their scene_gt_info as generated then (inside the image only)
    val_scenes: 2        # ... and their val: 2 scenes, every view (a cell validates every epoch)
  val_image_stride: 1
trainer:
  max_epochs: 12
extractor:
  roi_features: crop     # the tables were measured with zoom-in crops (the default is align since)
  conf_scale: 1.0        # ... and with the confidence target exp(-error) (DGECN's default is exp(-error / 4) since 2026-12-24)
  keypoint_head: offset  # ... with the paper's offset votes (DGECN's default is heatmap since 2026-12-25)
  symmetry_aware: false  # ... on the annotated poses' targets (DGECN's default is true since 2026-12-25)
dgpnp_refine: none       # ... and DG-PnP's pose unrefined (conf/pairing/dgecn_dgpnp.yaml refines it since 2026-12-25)
model:
  pose_from_step: 60
