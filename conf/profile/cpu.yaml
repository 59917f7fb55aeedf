# @package _global_
# profile=cpu: the largest run that is still informative on 2 CPU cores. The values depend on
# the data and live in conf/sizing/cpu_<data>.yaml (composed by train.yaml's
# `optional sizing: ${profile}_${data}`): cpu_sphere (16K samples, 2 epochs per head), cpu_synth
# (12 epochs: Table 1's first stage; the tables' cells are sized by conf/experiment_sizing/).
# On lmo / ycbv the defaults already are the CPU sizes (the pretrained Lite0, 128-px RoIs).
