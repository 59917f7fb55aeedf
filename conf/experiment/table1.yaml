# @package _global_
# The paper's Table 1: every correspondence extractor x every PnP head, ADD(-S)@0.1d per object.
#   python train.py -m experiment=table1                      # synth (default data), CPU sizes
#   python train.py -m experiment=table1 profile=smoke        # every cell in minutes (a test runs it)
#   python train.py -m experiment=table1 data=lmo profile=paper hydra/launcher=slurm
# Each cell trains its extractor and head end to end (model=dgecn, the composite loss; lambda4 = 0
# for the non-differentiable RANSAC-EPnP). The SweepTableWriter writes table1.md/.csv/.tex into
# the sweep directory (with the paper's numbers beside them on LM-O). The depth-free extractors
# (PVNet, SegDriven, GDR-Net) mark every hypothesis' depth unknown, which DG-PnP reads as such.
defaults:
  - override /model: dgecn
task_name: table1
callbacks:
  pose_images: null
  dgecn_images: null
hydra:
  sweeper:
    params:
      extractor: dgecn,pvnet,segdriven,gdrnet
      pnp: dgpnp,pointnet,patch,ransac_epnp,bpnp
  callbacks:
    sweep_table:          # the one-row-per-job table, renamed so it does not overwrite table1.md
      name: table1_jobs
    table1:
      _target_: callbacks.sweep_tables.SweepTableWriter
      tables: [table1]
