# @package _global_
# profile=paper on the built-in synth data: the paper's network (paper_images), 200 epochs of
# its 128 training images.
defaults:
  - paper_images

data:
  synth:
    scenes: 16
trainer:
  max_epochs: 200
