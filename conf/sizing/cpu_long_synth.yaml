# @package _global_
# profile=cpu_long on the built-in synth data: 128 training scenes (1024 images; generated
# once, ~2 min) and 5 epochs of them (640 steps, ~42 min on 2 AMD EPYC cores with Lite0).
# Distinct views beat repeats: at the same 640 steps, 64 scenes x 10 epochs reached 11.7 %
# ADD(-S)@0.1d on a common test split (data.synth.version=2), 128 scenes x 5 epochs 19.6 % (README),
# both with pnp.translation=lsq; with the depth translation (the default now) 23.8 %.
data:
  synth:
    scenes: 128
trainer:
  max_epochs: 5
