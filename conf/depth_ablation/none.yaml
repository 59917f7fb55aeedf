# @package _global_
# Table 4 cell: depth in the correspondence extractor off, in DG-PnP off.
extractor:
  use_depth: false
  depth_net: false
pnp:
  use_depth: false
  translation: lsq           # without depth: the translation from the keypoints alone
