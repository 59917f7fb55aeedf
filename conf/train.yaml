# python train.py [group=option ...] [key=value ...]
# Defaults: DGECN from images (model=dgecn extractor=dgecn pnp=dgpnp) on the built-in synth data.
# The PnP heads alone: model=pnp_stage extractor=simulated (BOP data) or data=sphere model=pnp_stage.
defaults:
  - _self_
  - data: synth
  - extractor: dgecn
  - pnp: dgpnp
  - model: dgecn
  - trainer: default
  - logger: tensorboard
  - callbacks: default
  - paths: default
  - hydra: default
  - runtime: default       # process settings: the C allocator (conf/runtime/default.yaml)
  - profile: null          # cpu | paper | cpu_long: run sizes, per data set in conf/sizing/<profile>_<data>.yaml
  - optional sizing: ${profile}_${data}
  - optional pairing: ${extractor}_${pnp}   # an extractor + head pair's own settings: conf/pairing/<extractor>_<pnp>.yaml
  - depth_ablation: null   # both | extractor_only | pnp_only | none: the depth cells of Table 4
  - table1_row: null       # dgecn | pvnet | segdriven | gdrnet: a row of Table 1 (experiment=table1)
  - experiment: null
  - optional experiment_sizing: ${experiment}_${profile}_${data}   # an experiment's own sizes: conf/experiment_sizing/<experiment>_<profile>_<data>.yaml
  - debug: null

task_name: train
seed: 42
train: true
test: true
# resume training from this checkpoint
ckpt_path: null
# metric returned to a Hydra sweeper (e.g. Optuna)
optimized_metric: val/add_mean
