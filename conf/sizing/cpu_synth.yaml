# @package _global_
# profile=cpu on the built-in synth data: the Table 1 / Table 4 sweeps on 2 CPU cores (README,
# "Reproducing the paper"; ~75 + ~30 min). Every extractor (and every cell of DGECN's row, end to
# end) trains 7 epochs of the default 128 training images (112 steps), with L_p from step 40; a
# frozen extractor's heads train the same 112 steps. Meant with
# extractor/backbone=efficientnet_lite0 (ImageNet-pretrained, the [pretrained] extra): at equal
# wall time its keypoints are 2x closer than the from-scratch ResNet's (issue 9's note).
trainer:
  max_epochs: 7
model:
  pose_from_step: 40
