# @package _global_
# profile=paper on lmo: the paper's network (paper_images), 40 epochs of train_pbr (GDR-Net's schedule).
defaults:
  - paper_images

trainer:
  max_epochs: 40
