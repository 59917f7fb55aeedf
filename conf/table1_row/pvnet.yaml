# @package _global_
# Table 1, pvnet row: the extractor trained once by `python train.py -m experiment=table1_extractors`
# (same data, profile and seed), loaded frozen; each cell trains only its head (L_p).
defaults:
  - override /extractor: pvnet
model:
  init_from:
    extractor: ${paths.log_dir}/table1_extractors/${hydra:runtime.choices.data}-${hydra:runtime.choices.profile}-s${seed}/pvnet/checkpoints/last.ckpt
  freeze: [extractor]
