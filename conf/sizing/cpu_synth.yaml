# @package _global_
# profile=cpu on the built-in synth data, 2 CPU cores: 12 epochs of the default 128 training
# images (192 steps; ~7-11 min per extractor with Lite0), L_p from step 60. This is Table 1's
# first stage (each extractor on its own losses); the tables' other stages have their own sizes
# in conf/experiment_sizing/{table1,table4}_cpu_synth.yaml. Meant with
# extractor/backbone=efficientnet_lite0 (ImageNet-pretrained, the [pretrained] extra): at equal
# wall time its keypoints are 2x closer than the from-scratch ResNet's (issue 9's note).
trainer:
  max_epochs: 12
model:
  pose_from_step: 60
