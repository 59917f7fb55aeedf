# @package _global_
# Table 1, DGECN row: the extractor trained once by `python train.py -m experiment=table1_extractors`
# on its own losses (L_d, L_s, L_k; same data, profile, backbone and seed), like the other rows';
# then every cell trains DGECN end to end with its head (the composite loss, L_p from the first
# step; lambda4 = 0 for RANSAC-EPnP), for the same steps as the other rows' heads. The end-to-end
# training is what the row tests (paper 3.4); the same stage-1 budget keeps the rows comparable.
defaults:
  - override /extractor: dgecn
model:
  init_from:
    extractor: ${table1_extractors_dir}/dgecn/checkpoints/last.ckpt
  pose_from_step: 0
