# @package _global_
# Table 4 cell: depth in the correspondence extractor on, in DG-PnP on.
extractor:
  use_depth: true
  depth_net: true
pnp:
  use_depth: true
  translation: depth         # the depth also sets the translation (conf/pairing/dgecn_dgpnp.yaml)
