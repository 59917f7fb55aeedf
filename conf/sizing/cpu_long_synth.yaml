# @package _global_
# profile=cpu_long on the built-in synth data: 4x the training scenes (512 images; generated
# once, ~1 min) and 10 epochs of them (640 steps, ~60-90 min on 2 CPU cores with Lite0).
data:
  synth:
    scenes: 64
trainer:
  max_epochs: 10
