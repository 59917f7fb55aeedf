# @package _global_
# Optuna over the PnP head's learning rate and width on the sphere benchmark
# (hydra-optuna-sweeper; pip install -e ".[cluster]"):
#   python train.py -m experiment=optuna_pnp                     # 12 trials, TPE
#   python train.py -m experiment=optuna_pnp hydra.sweeper.n_trials=40 hydra/launcher=slurm
# Each trial returns optimized_metric (the best checkpoint's val/add_mean, metres) to Optuna.
defaults:
  - override /data: sphere
  - override /extractor: simulated
  - override /model: pnp_stage
  - override /pnp: dgpnp
  - override /profile: cpu
  - override /hydra/sweeper: optuna
task_name: optuna_pnp
optimized_metric: val/add_mean
callbacks:
  pose_images: null
hydra:
  sweeper:
    direction: minimize
    study_name: optuna_pnp
    n_trials: 12
    n_jobs: 1
    sampler:
      seed: 0
    params:
      model.optimizer.lr: tag(log, interval(3e-4, 1e-2))
      pnp.point_dim: choice(64, 128, 256)
      pnp.emb_dim: choice(256, 512)
