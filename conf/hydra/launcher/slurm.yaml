# A SLURM cluster through hydra-submitit-launcher (pip install -e ".[cluster]"):
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu pnp=dgpnp,pointnet,patch
# Every job gets one GPU; the sweep's table is written by the SweepTableWriter callback
# once all jobs have finished (it reads their metrics.json, so any launcher works).
defaults:
  - submitit_slurm
timeout_min: 1440
nodes: 1
tasks_per_node: 1         # with trainer=ddp trainer.devices=N set tasks_per_node and gpus_per_node to N
gpus_per_node: 1
cpus_per_task: 8
mem_gb: 64
partition: null
account: null
array_parallelism: 64
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
