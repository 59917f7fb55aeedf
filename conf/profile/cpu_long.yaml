# @package _global_
# profile=cpu_long: DGECN past the 30-min default on 2 CPU cores: the ImageNet-pretrained
# EfficientNet-Lite0 backbone (the [pretrained] extra, in [dev]) here, and per data set in
# conf/sizing/cpu_long_<data>.yaml (synth: 8x the scenes, 5 epochs). Image extractors only.
defaults:
  - override /extractor/backbone: efficientnet_lite0
