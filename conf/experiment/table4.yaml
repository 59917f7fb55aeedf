# @package _global_
# The paper's Table 4: DGECN + DG-PnP with depth on/off in the extractor and in DG-PnP
# (conf/depth_ablation/*.yaml), ADD(-S)@0.1d and AUC of ADD-S.
#   python train.py -m experiment=table4 [profile=smoke|cpu_long] [data=lmo profile=paper]
defaults:
  - override /model: dgecn
  - override /extractor: dgecn
  - override /pnp: dgpnp
task_name: table4
dgpnp_refine: none      # the paper's DG-PnP cell: its pose as regressed, like the other learned heads' (conf/pairing/dgecn_dgpnp.yaml)
callbacks:
  pose_images: null
  dgecn_images: null
hydra:
  sweeper:
    params:
      depth_ablation: both,extractor_only,pnp_only,none
  callbacks:
    sweep_table:          # the one-row-per-job table, renamed so it does not overwrite table4.md
      name: table4_jobs
    table4:
      _target_: callbacks.sweep_tables.SweepTableWriter
      tables: [table4, curves]
