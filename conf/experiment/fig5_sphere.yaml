# @package _global_
# The paper's Fig. 5 on the sphere benchmark: every PnP head, ADD error against noise at 10 %
# and 30 % outliers.
#   python train.py -m experiment=fig5_sphere                 # profile=cpu, ~22 min on 2 cores
#   python train.py -m experiment=fig5_sphere profile=paper   # 20K samples, 200 epochs, GPU
# At the end the SweepTableWriter callback reads each job's metrics.json and writes fig5.csv,
# fig5.md and fig5.png into the sweep directory.
defaults:
  - override /data: sphere
  - override /extractor: simulated   # the sphere brings its correspondences; PnPStage reads them
  - override /model: pnp_stage
  - override /profile: cpu
task_name: fig5_sphere
callbacks:
  pose_images: null       # keep the sweep light; TensorBoard still gets every curve
hydra:
  sweeper:
    params:
      pnp: oracle,ransac_epnp,ransac_epnp_opencv,cluster,bpnp,pointnet,patch,dgpnp
  callbacks:
    fig5_table:
      _target_: callbacks.sweep_tables.SweepTableWriter
      tables: [fig5]
