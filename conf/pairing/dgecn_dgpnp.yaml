# @package _global_
# Settings of an extractor + PnP head pair (train.yaml's `optional pairing: ${extractor}_${pnp}`).
# DGECN's extractor with DG-PnP, the paper's pair: the translation's depth comes from the DRN depth
# of the hypotheses (pnp.translation=depth: lsq's ray at the median depth of the visible surface
# plus a regressed offset), not from the keypoints' spread alone (lsq; measured: docs/dgecn_defaults.md).
# Table 4's cells without depth in DG-PnP set lsq (conf/depth_ablation/).
# Its pose is refined at val/test by LM on the hypotheses' robust centres (pnp.refine=gn; ours, not the
# paper's), which keeps the depth map's range: rotation alone +8-10 points with the heatmap keypoints
# (docs/dgecn_defaults.md). Where a profile or a table is measured as the paper's method it sets
# dgpnp_refine: none (a top-level key read only here, so the other heads' `refine` keep their own values).
pnp:
  translation: depth
  refine: ${oc.select:dgpnp_refine,gn}
