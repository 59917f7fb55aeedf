# SegDriven (Hu et al. 2019): per-cell segmentation + per-keypoint 2D offsets and confidences
# (target exp(-offset error)), no depth. DGECN's correspondence stage without its depth
# (conf/extractor/dgecn.yaml: the same backbone, instances, RoIs and grid).
defaults:
  - dgecn
  - _self_

_target_: dgecn.extractors.SegDrivenExtractor
use_depth: false
conf_scale: 1.0           # SegDriven's confidence target exp(-error), grid cells (DGECN's default is 4)
keypoint_head: offset     # SegDriven's per-cell votes (DGECN's default is heatmap)
symmetry_aware: false     # the original trains on the annotated pose (DGECN's default is true)
keypoints: bbox           # bbox (the original's 8 box corners + the centre) | fps (DGECN's FPS keypoints + the centre)
