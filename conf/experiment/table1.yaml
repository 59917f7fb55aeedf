# @package _global_
# The paper's Table 1: every correspondence extractor x every PnP head, ADD(-S)@0.1d per object.
#   python train.py -m experiment=table1_extractors && python train.py -m experiment=table1            # synth, CPU sizes
#   python train.py -m experiment=table1_extractors profile=smoke && python train.py -m experiment=table1 profile=smoke
#   ... data=lmo profile=paper hydra/launcher=slurm
# Every row starts from its extractor, trained once by the first stage on its own losses. The
# DGECN row then trains end to end with the composite loss (lambda4 = 0 for RANSAC-EPnP); the
# PVNet, SegDriven and GDR-Net rows keep their extractor frozen and train only the head
# (conf/table1_row/*.yaml). Both for the same steps (conf/experiment_sizing/table1_<profile>_<data>.yaml). Every cell is tested from images
# (instances from the segmentation). The SweepTableWriter writes table1.md/.csv/.tex into the
# sweep directory (with the paper's numbers beside them on LM-O). The depth-free extractors
# mark every hypothesis' depth as unknown, which DG-PnP reads as such.
defaults:
  - override /model: dgecn
task_name: table1
dgpnp_refine: none      # the paper's DG-PnP cell: its pose as regressed, like the other learned heads' (conf/pairing/dgecn_dgpnp.yaml)
# where experiment=table1_extractors put the rows' extractors (its hydra.sweep.dir)
table1_extractors_dir: ${paths.log_dir}/table1_extractors/${hydra:runtime.choices.data}-${hydra:runtime.choices.profile}-${extractor.backbone.name}-s${seed}
callbacks:
  pose_images: null
  dgecn_images: null
hydra:
  sweeper:
    params:
      table1_row: dgecn,pvnet,segdriven,gdrnet
      pnp: dgpnp,pointnet,patch,ransac_epnp,bpnp
  callbacks:
    sweep_table:          # the one-row-per-job table, renamed so it does not overwrite table1.md
      name: table1_jobs
    table1:
      _target_: callbacks.sweep_tables.SweepTableWriter
      tables: [table1, curves]
