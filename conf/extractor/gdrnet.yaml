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
xyz_weight: 1.0           # the three terms of loss_kp (x model.lambdas.kp)
mask_weight: 1.0
region_weight: 1.0
# symmetry_aware (dgecn.yaml's, false): true re-expresses the xyz and region targets of symmetric objects in their
# canonical equivalent pose (ours; GDR-Net trains on the annotated pose)
