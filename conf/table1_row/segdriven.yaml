# @package _global_
# Table 1, segdriven row: the extractor trained once by `python train.py -m experiment=table1_extractors`
# (same data, profile and seed), loaded frozen; each cell trains only its head (L_p).
defaults:
  - override /extractor: segdriven
model:
  init_from:
    extractor: ${paths.log_dir}/table1_extractors/${hydra:runtime.choices.data}-${hydra:runtime.choices.profile}-s${seed}/segdriven/checkpoints/last.ckpt
  freeze: [extractor]
