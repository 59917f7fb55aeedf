# PVNet (Peng et al. 2019): segmentation + per-cell unit vectors to the 8 FPS keypoints + the
# centre, RANSAC voting -> per keypoint the voting hypotheses weighted by their inlier ratios.
# The room is DGECN's (conf/extractor/dgecn.yaml: the same backbone, FPN, instances from the
# segmentation, zoom-in RoIs and grid); PVNet has no depth network.
defaults:
  - dgecn
  - _self_

_target_: dgecn.extractors.PVNetExtractor
use_depth: false
keypoint_head: offset     # its own vectors (DGECN's keypoint_head does not apply; its default is heatmap)
symmetry_aware: false     # the original trains on the annotated pose (DGECN's default is true)
inlier_cos: 0.999         # a cell votes for a hypothesis when cos(vector, direction to it) >= this (clean-pvnet)
vote_seed: 0              # the pair sampling's seed
vector_weight: 10.0       # x model.lambdas.kp (0.1) = 1: PVNet's 1:1 vector : segmentation loss
seg_gamma: 0.0            # PVNet's segmentation loss is the cross-entropy (focal with gamma 0)
