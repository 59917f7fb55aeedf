# @package _global_
# Table 1, gdrnet row: the extractor trained once by `python train.py -m experiment=table1_extractors`
# (same data, profile, backbone and seed), loaded frozen; each cell trains only its head (L_p).
defaults:
  - override /extractor: gdrnet
model:
  init_from:
    extractor: ${table1_extractors_dir}/gdrnet/checkpoints/last.ckpt
  freeze: [extractor]
  pose_from_step: 0       # the extractor is trained: the head learns from the first step
