# @package _global_
# profile=cpu: the largest run that is still informative on 2 CPU cores. The values depend on
# the data and live in conf/sizing/cpu_<data>.yaml (composed by train.yaml's
# `optional sizing: ${profile}_${data}`): cpu_sphere (16K samples, 2 epochs per head), cpu_synth
# (the Table 1 / Table 4 sweeps: 7 epochs per cell, with extractor/backbone=efficientnet_lite0).
# On lmo / ycbv the defaults already are the CPU sizes (ResNet-18 at width 0.5, 128-px RoIs).
