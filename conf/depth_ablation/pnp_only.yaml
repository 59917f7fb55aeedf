# @package _global_
# Table 4 cell: depth in the correspondence extractor off, in DG-PnP on (the depth network still runs for DG-PnP's features).
extractor:
  use_depth: false
  depth_net: true
pnp:
  use_depth: true
  translation: depth         # the depth also sets the translation (conf/pairing/dgecn_dgpnp.yaml)
