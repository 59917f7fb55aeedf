# @package _global_
# Table 4 cell: depth in the correspondence extractor on, in DG-PnP off.
extractor:
  use_depth: true
  depth_net: true
pnp:
  use_depth: false
  translation: lsq           # without depth: the translation from the keypoints alone
