# @package _global_
# Table 1, first stage: train the DGECN, PVNet, SegDriven and GDR-Net extractors once each (their
# own losses; the RANSAC-EPnP head trains nothing, lambda4 = 0), into a path keyed by data,
# profile, backbone and seed that experiment=table1's rows load:
#   outputs/table1_extractors/<data>-<profile>-<backbone>-s<seed>/<extractor>/checkpoints/last.ckpt
#   python train.py -m experiment=table1_extractors [profile=smoke] && python train.py -m experiment=table1 [profile=smoke]
defaults:
  - override /model: dgecn
  - override /pnp: ransac_epnp
task_name: table1_extractors
callbacks:
  pose_images: null
  dgecn_images: null
hydra:
  sweep:
    dir: ${paths.log_dir}/table1_extractors/${hydra.runtime.choices.data}-${hydra.runtime.choices.profile}-${extractor.backbone.name}-s${seed}
    subdir: ${hydra:runtime.choices.extractor}
  sweeper:
    params:
      extractor: dgecn,pvnet,segdriven,gdrnet
  callbacks:
    curves:             # each extractor's learning curves, curves.csv / .png in the sweep directory
      _target_: callbacks.sweep_tables.SweepTableWriter
      tables: [curves]
