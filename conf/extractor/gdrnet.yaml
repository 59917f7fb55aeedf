# GDR-Net (Wang et al. 2021): per RoI cell the model-frame xyz (normalised by the extent), the
# visible mask and the surface region (data.num_regions FPS regions); L1 / BCE / CE losses. Dense
# form for Patch-PnP (pnp=patch pnp.in_channels=69: xyz + 2D coordinates + 64 region
# attentions), sparse form (mask cells grouped by their nearest keypoint, x3d = the predicted
# xyz) for every other head. DGECN's room (conf/extractor/dgecn.yaml), no depth.
defaults:
  - dgecn
  - _self_

_target_: dgecn.extractors.GDRNetExtractor
use_depth: false
num_regions: ${oc.select:data.num_regions,64}
# The three terms of loss_kp, which the module weighs by model.lambdas.kp (0.1, set for DGECN's L_k in grid
# cells): 10 x 0.1 = 1 each, GDR-Net's own weights beside L_p at 1 (its L = L_pose + L_geom). At 1 x 0.1,
# L_p (~0.3) outweighed them tenfold from pose_from_step on and the run gave no pose: 0.0 % against 8.4 %
# with these (docs/dgecn_synth_measurements.md).
xyz_weight: 10.0
mask_weight: 10.0
region_weight: 10.0
keypoint_head: offset     # its own coordinates (DGECN's keypoint_head does not apply; its default is heatmap)
symmetry_aware: false     # true re-expresses the xyz and region targets of symmetric objects in their canonical
                          # equivalent pose (ours; GDR-Net trains on the annotated pose; DGECN's default is true)
