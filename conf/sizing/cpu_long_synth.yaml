# @package _global_
# profile=cpu_long on the built-in synth data: 384 training scenes (3072 images; generated once,
# ~3-6 min) and 3 epochs of them (1152 steps, 40-95 min on 2 AMD EPYC cores with Lite0, by host), validated
# every 192 steps. Its runs and why these sizes: docs/dgecn_defaults.md (README's summary).
data:
  synth:
    scenes: 384
extractor:
  roi_features: crop       # not the 30-min default's align: here its rotation fell behind (with the offset votes)
  conf_scale: 1.0          # not the 30-min default's 4, which scored below 1 here (with the offset votes)
  # keypoint_head, symmetry_aware and DG-PnP's refine are the 30-min default's (heatmap, symmetric targets, gn):
  # 59.2 % at seed 42 against the paper's offset votes' 37.9 (docs/dgecn_defaults.md)
trainer:
  max_epochs: 3             # 4 did not pay with the offset votes: the DRN depth limits
  val_check_interval: 0.5   # twice an epoch (a fraction, so other sizes keep working: 192 steps here)
