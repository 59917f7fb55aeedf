# @package _global_
# DGECN on the built-in synth data (model=dgecn, data=synth) past the 30-min default on 2 CPU
# cores: the ImageNet-pretrained EfficientNet-Lite0 backbone (the [pretrained] extra, in [dev]),
# 4x the training scenes (512 images; generated once, ~1 min) and 10 epochs of them (640 steps,
# ~60 min). `python train.py profile=cpu_long`. For the PnP heads on the sphere benchmark use
# profile=cpu.
defaults:
  - override /extractor/backbone: efficientnet_lite0

data:
  synth:
    scenes: 64
trainer:
  max_epochs: 10
