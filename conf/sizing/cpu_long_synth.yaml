# @package _global_
# profile=cpu_long on the built-in synth data: 384 training scenes (3072 images; generated once,
# ~3-5 min) and 3 epochs of them (1152 steps, 45-95 min on 2 AMD EPYC cores with Lite0, by host), validated
# every 192 steps. Its runs and why these sizes: docs/dgecn_defaults.md (README's summary: 30.0-40.4 %
# ADD(-S)@0.1d over seven runs, two of them on the corrected data; with experiment=depth_refit and model.test_refine=icp 33.8-53.5 %).
data:
  synth:
    scenes: 384
extractor:
  roi_features: crop       # not the 30-min default's align: here its rotation falls behind
  conf_scale: 1.0          # not the 30-min default's 4, which scored below 1 here
  keypoint_head: offset    # the paper's offset votes and ...
  symmetry_aware: false    # ... the annotated poses' targets: its runs were measured so (the 30-min default's heatmap is unmeasured here)
dgpnp_refine: none         # ... and DG-PnP's pose unrefined (with the offsets LM did not pay here: docs/dgecn_defaults.md)
trainer:
  max_epochs: 3             # 4 did not pay: the DRN depth limits
  val_check_interval: 0.5   # twice an epoch (a fraction, so other sizes keep working: 192 steps here)
