# python eval.py [group=option ...] ckpt_path=... (ckpt_path is optional for heads without weights)
defaults:
  - _self_
  - data: synth
  - extractor: simulated
  - pnp: ransac_epnp
  - model: pnp_stage
  - trainer: default
  - logger: tensorboard
  - callbacks: eval
  - paths: default
  - hydra: default
  - profile: null
  - experiment: null
  - debug: null

task_name: eval
seed: 42
ckpt_path: null
