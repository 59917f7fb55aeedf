# @package _global_
# profile=cpu_long: DGECN past the 30-min default on 2 CPU cores (the default's Lite0 backbone);
# the sizes per data set live in conf/sizing/cpu_long_<data>.yaml (synth: 384 scenes, 3 epochs).
