# submitit's local executor: the jobs of a sweep run as separate processes on this machine
# (how the SLURM launcher behaves, without a cluster; tested in CI):
#   python train.py -m hydra/launcher=local experiment=sphere pnp=cluster,ransac_epnp
defaults:
  - submitit_local
timeout_min: 60
cpus_per_task: 1
gpus_per_node: 0
tasks_per_node: 1
nodes: 1
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
