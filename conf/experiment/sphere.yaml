# @package _global_
# The sphere correspondence benchmark with a PnP head alone (the benchmark brings its
# correspondences, so no image network):  python train.py experiment=sphere pnp=dgpnp
defaults:
  - override /data: sphere
  - override /extractor: simulated
  - override /model: pnp_stage
task_name: sphere
