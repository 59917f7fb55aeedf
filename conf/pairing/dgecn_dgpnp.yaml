# @package _global_
# Settings of an extractor + PnP head pair (train.yaml's `optional pairing: ${extractor}_${pnp}`).
# DGECN's extractor with DG-PnP, the paper's pair: the translation's depth comes from the DRN depth
# of the hypotheses (pnp.translation=depth: lsq's ray at the median depth of the visible surface
# plus a regressed offset), not from the keypoints' spread alone (lsq; measured: docs/dgecn_defaults.md).
# Table 4's cells without depth in DG-PnP set lsq (conf/depth_ablation/).
pnp:
  translation: depth
