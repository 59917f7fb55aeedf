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
  - runtime: default       # process settings: the C allocator (conf/runtime/default.yaml)
  - profile: null          # cpu | paper | cpu_long: run sizes, per data set in conf/sizing/<profile>_<data>.yaml
  - optional sizing: ${profile}_${data}
  - optional pairing: ${extractor}_${pnp}   # an extractor + head pair's own settings: conf/pairing/<extractor>_<pnp>.yaml
  - depth_ablation: null   # both | extractor_only | pnp_only | none: the depth cells of Table 4
  - table1_row: null       # dgecn | pvnet | segdriven | gdrnet: a row of Table 1 (experiment=table1)
  - experiment: null
  - debug: null

task_name: eval
seed: 42
ckpt_path: null
