# python train.py [group=option ...] [key=value ...]
defaults:
  - _self_
  - data: synth
  - extractor: simulated
  - pnp: dgpnp
  - model: pnp_stage
  - trainer: default
  - logger: tensorboard
  - callbacks: default
  - paths: default
  - hydra: default
  - profile: null
  - experiment: null
  - debug: null

task_name: train
seed: 42
train: true
test: true
# resume training from this checkpoint
ckpt_path: null
# metric returned to a Hydra sweeper (e.g. Optuna)
optimized_metric: val/add_mean
