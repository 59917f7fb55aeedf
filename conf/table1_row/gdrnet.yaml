# @package _global_
# Table 1, gdrnet row: the extractor trained once by `python train.py -m experiment=table1_extractors`
# (same data, profile and seed), loaded frozen; each cell trains only its head (L_p).
defaults:
  - override /extractor: gdrnet
model:
  init_from:
    extractor: ${paths.log_dir}/table1_extractors/${hydra:runtime.choices.data}-${hydra:runtime.choices.profile}-s${seed}/gdrnet/checkpoints/last.ckpt
  freeze: [extractor]
